"""The exact vectorised decimal parser against numpy's own: bit for bit, or it steps aside.

Random tables (signs, '+', leading zeros, '.5', '5.', '-0', exponents, tabs, CRLF, trailing
spaces, blank lines) must parse to what np.loadtxt and np.array(block.split(), float) give;
random near-numbers must be refused whenever numpy refuses them. Then the loaders: every
corpus file and the Stanford dragon load to identical arrays with the parser and without it
(`legacy`: the code as it was, on the same bytes), and bad files keep their one-line errors.
"""

from __future__ import annotations

import contextlib
import io
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gatekeeper.errors import ModelError
from gatekeeper.models.formats import decimals
from gatekeeper.models.formats.decimals import parse_numbers, parse_rows
from gatekeeper.models.load import load_model


def _loadtxt(block: bytes, dtype=np.float64):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "input contained no data"
        try:
            return np.loadtxt(io.BytesIO(block), dtype=dtype, ndmin=2, comments=None)
        except ValueError:
            return None


def _split(block: bytes, dtype=np.float64):
    try:
        return np.array(block.split(), dtype=dtype)
    except (ValueError, OverflowError):
        return None


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    """Equal dtype, shape and bits (so -0.0 is not 0.0)."""
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _number(draw, int_digits: int, frac_digits: int, max_exp: int) -> str:
    sign = draw(st.sampled_from(["", "", "-", "+"]))
    whole = draw(st.text("0123456789", min_size=0, max_size=int_digits))
    frac = draw(st.text("0123456789", min_size=0, max_size=frac_digits))
    dot = draw(st.booleans())
    if not whole and not (dot and frac):
        whole = draw(st.sampled_from(["0", "5", "007"]))
    text = sign + whole + ("." + frac if dot else "")
    if draw(st.integers(0, 3)) == 0:
        text += draw(st.sampled_from("eE")) + draw(st.sampled_from(["", "-", "+"])) + str(draw(st.integers(0, max_exp)))
    return text


@st.composite
def tables(draw, int_digits=7, frac_digits=8, max_exp=14):
    """(text, every token on the fast path): a table with random spacing and line ends."""
    rows, cols = draw(st.integers(1, 12)), draw(st.integers(1, 5))
    newline = draw(st.sampled_from(["\n", "\r\n"]))
    lines = []
    for _ in range(rows):
        cells = [_number(draw, int_digits, frac_digits, max_exp) for _ in range(cols)]
        gaps = [draw(st.sampled_from([" ", "\t", "  ", " \t "])) for _ in cells]
        line = draw(st.sampled_from(["", " ", "\t"])) + "".join(c + g for c, g in zip(cells, gaps))
        lines.append(line if draw(st.booleans()) else line.rstrip())
        if draw(st.integers(0, 5)) == 0:
            lines.append(draw(st.sampled_from(["", "  ", "\t"])))  # a blank line
    return newline.join(lines) + draw(st.sampled_from(["", newline]))


@settings(max_examples=300, deadline=None)
@given(tables())
def test_tables_parse_bit_for_bit_as_loadtxt_and_split(text):
    block = text.encode()
    got = parse_rows(block)
    assert got is not None, text  # every token here is on the fast path: it must be taken
    assert _same(got, _loadtxt(block)), text
    assert _same(parse_numbers(block), _split(block)), text


@settings(max_examples=300, deadline=None)
@given(tables(int_digits=12, frac_digits=12, max_exp=400))
def test_long_significands_and_large_exponents_are_exact_or_refused(text):
    block = text.encode()
    got = parse_rows(block)
    assert got is None or _same(got, _loadtxt(block)), text
    flat = parse_numbers(block)
    assert flat is None or _same(flat, _split(block)), text


@settings(max_examples=200, deadline=None)
@given(st.lists(st.lists(st.integers(-2**31, 2**31 - 1), min_size=3, max_size=3), min_size=1, max_size=30),
       st.sampled_from(["\n", "\r\n"]), st.booleans())
def test_integer_tables_as_loadtxt(rows, newline, plus):
    text = newline.join(" ".join(("+" if plus and v > 0 else "") + str(v) for v in row) + " " for row in rows)
    block = text.encode()
    for dtype in (np.int32, np.int64):
        got = parse_rows(block, dtype)
        assert got is not None and _same(got, _loadtxt(block, dtype)), text
    assert _same(parse_numbers(block, integer=True), _split(block, np.int64))


@settings(max_examples=500, deadline=None)
@given(st.text("0123456789+-.eE \t\n\r", max_size=40) | st.text("0123456789.-e \n,xn_ai\x0b\x00", max_size=30))
def test_near_numbers_are_refused_whenever_numpy_refuses_them(text):
    block = text.encode()
    for dtype in (np.float64, np.int32):
        got = parse_rows(block, dtype)
        if got is not None:
            expected = _loadtxt(block, dtype)
            assert expected is not None and _same(got, expected), text
    for integer, dtype in ((False, np.float64), (True, np.int64)):
        flat = parse_numbers(block, integer)
        if flat is not None:
            expected = _split(block, dtype)
            assert expected is not None and _same(flat, expected), text


def test_the_cases_named_in_the_grammar():
    block = b"-0 +5 .5 5. 007 -.25 1e5 1E-3 +1.5e+02 5.e3 .5E1 0.000123\n"
    assert _same(parse_rows(block), _loadtxt(block))
    assert np.signbit(parse_rows(block)[0, 0])  # -0 keeps its sign
    for bad in (b"1e", b"e5", b".", b"-", b"+-1", b"1-2", b"1.5.5", b"1e5.5", b"1e+-5", b"-.e5",
                b"inf", b"nan", b"0x10", b"1_0", b"1,5", b"1d5", b"\xc2\xb5"):
        assert parse_rows(b"1 " + bad + b"\n") is None, bad
        assert parse_numbers(b"1 " + bad) is None, bad
    assert parse_rows(b"1 2\r3 4\r") is None  # a lone CR: loadtxt's error, not ours
    assert parse_rows(b"1 2\n3\n") is None  # ragged rows
    assert parse_rows(b"2147483648 1\n", np.int32) is None and parse_rows(b"3.0 1\n", np.int32) is None
    assert parse_rows(b"") is None and parse_rows(b"\n \n") is None


def test_chunks_join_without_losing_or_splitting_a_row(monkeypatch):
    monkeypatch.setattr(decimals, "_CHUNK", 64)  # many chunks, each cut after a newline
    rng = np.random.default_rng(7)
    values, places = rng.normal(0, 50, (500, 3)), rng.integers(0, 7, (500, 3))
    block = "".join(" ".join(f"{v:.{k}f}" for v, k in zip(row, ks)) + ("\n\n" if i % 17 == 0 else "\n")
                    for i, (row, ks) in enumerate(zip(values, places))).encode()
    assert _same(parse_rows(block), _loadtxt(block))
    assert _same(parse_numbers(block), _split(block))
    for at in (100, len(block) // 2, len(block) - 5):  # a refusal in any chunk refuses the block
        bad = block[:at] + b"x" + block[at:]
        assert parse_rows(bad) is None and parse_numbers(bad) is None


# ---------------------------------------------------------------------------- the loaders, before and after


@pytest.fixture
def legacy():
    """A context in which the loaders run as before the parser: every block goes to numpy."""
    @contextlib.contextmanager
    def context():
        with pytest.MonkeyPatch.context() as patch:
            patch.setattr(decimals, "parse_rows", lambda block, dtype=np.float64: None)
            patch.setattr(decimals, "parse_numbers", lambda block, integer=False: None)
            yield
    return context


def _outcome(path, **options):
    try:
        model = load_model(path, **options)
    except ModelError as exc:
        return str(exc)
    return model


def _assert_same_outcome(new, old, label):
    if isinstance(old, str) or isinstance(new, str):
        assert new == old, label
        return
    assert _same(new.vertices, old.vertices), label
    assert (new.faces is None and old.faces is None) or _same(new.faces, old.faces), label
    assert new.notes == old.notes and new.format == old.format, label


@pytest.fixture
def fast_calls(monkeypatch):
    """How many blocks the exact parser accepted (to prove the tests reach it)."""
    calls = []
    for name in ("parse_rows", "parse_numbers"):
        original = getattr(decimals, name)

        def spy(*args, _original=original, **kwargs):
            result = _original(*args, **kwargs)
            calls.append(result is not None)
            return result
        monkeypatch.setattr(decimals, name, spy)
    return calls


@pytest.mark.corpus
def test_every_corpus_file_loads_as_before(corpus_dir, legacy, fast_calls):
    files = sorted(p for p in corpus_dir.iterdir() if p.is_file() and p.name != "manifest.csv")
    new = {p.name: _outcome(p) for p in files}
    with legacy():
        old = {p.name: _outcome(p) for p in files}
    for name in new:
        _assert_same_outcome(new[name], old[name], name)
    assert sum(fast_calls) >= 10  # the corpus's ASCII files did go through the parser


def test_the_dragon_loads_as_before(dragon_path, legacy, fast_calls):
    for options in ({"points_only": True}, {"up": "y", "scale_to_height_mm": 100.0}):
        new = _outcome(dragon_path, **options)
        with legacy():
            old = _outcome(dragon_path, **options)
        assert not isinstance(new, str)
        _assert_same_outcome(new, old, options)
    assert all(fast_calls) and len(fast_calls) >= 3  # vertices, then vertices and faces


PLY_HEAD = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n" \
           b"element face 1\nproperty list uchar int vertex_indices\nend_header\n"


@pytest.mark.parametrize("name,data", [
    ("word.ply", PLY_HEAD + b"0 0 0\n1 0 zero\n0 1 0\n3 0 1 2\n"),
    ("ragged.ply", PLY_HEAD + b"0 0 0\n1 0\n0 1 0\n3 0 1 2\n"),
    ("hex.ply", PLY_HEAD + b"0 0 0\n0x1 0 0\n0 1 0\n3 0 1 2\n"),
    ("nan.ply", PLY_HEAD + b"0 0 0\nnan 0 0\n0 1 0\n3 0 1 2\n"),
    ("floatindex.ply", PLY_HEAD + b"0 0 0\n1 0 0\n0 1 0\n3 0 1.0 2\n"),
    ("bigindex.ply", PLY_HEAD + b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2147483648\n"),
    ("comma.xyz", b"1 2 3\n4 5,5 6\n7 8 9\n"),
    ("word.xyz", b"1 2 3\n4 five 6\n7 8 9\n"),
    ("inf.off", b"OFF\n3 1 0\n0 0 0\n1 inf 0\n0 1 0\n3 0 1 2\n"),
    ("badface.off", b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 x 2\n"),
    ("word.obj", b"v 0 0 0\nv 1 0 1e\nv 0 1 0\nf 1 2 3\n"),
    ("floatface.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2.0 3\n"),
    ("word.stl", b"solid s\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 x\nvertex 0 1 0\n"
                 b"endloop\nendfacet\nendsolid s\n"),
])
def test_bad_ascii_files_keep_their_one_line_error(tmp_path, legacy, name, data):
    path = tmp_path / name
    path.write_bytes(data)
    new = _outcome(path)
    with legacy():
        old = _outcome(path)
    _assert_same_outcome(new, old, name)
    if isinstance(new, str):
        assert new.startswith(str(path) + ": ") and "\n" not in new


def test_vertex_rows_stop_inflating_only_after_the_last_vertex_row_has_ended():
    """VertexRows, told the inflated chunks of a points-only PLY, says True once the last vertex
    row's newline has come (blank lines are not rows), whatever the chunk boundaries."""
    from gatekeeper.models.formats.ply import VertexRows

    head = b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n" \
           b"element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    body = b"\n0 0 0\n\n1 0 0\n0 1.25 0\n3 0 1 2\n"
    data = head + body
    complete = len(head) + body.index(b"1.25 0\n") + len(b"1.25 0\n")  # bytes needed for every vertex row
    for cut in range(1, len(data)):
        for step in (1, 7, cut):
            rows, done_at = VertexRows(), None
            for at in range(0, cut, step):
                if rows(data[at:min(at + step, cut)]):
                    done_at = min(at + step, cut)
                    break
            assert (done_at is not None) == (cut >= complete), (cut, step)
            assert done_at is None or done_at >= complete, (cut, step)
