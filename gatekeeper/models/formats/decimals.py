"""Whitespace-separated decimal numbers parsed exactly by numpy, or None to let numpy's loadtxt judge them.

The route is Clinger's fast path (docs/performance.md, "Loading ASCII"): a number's digits,
at most 15 of them, summed in float64 are an exact integer; one multiplication or division
by an exact power of ten 10**k (|k| <= 22) then rounds once, correctly, so the result is the
float64 strtod (and np.loadtxt, and float()) gives. A valid number outside that route (more
digits, a larger exponent) is parsed by float(); anything else, including a single token
float() would accept but this grammar does not (inf, nan, hex, '1_0'), makes the whole block
return None, so the caller's own parser and its error messages decide.
"""

from __future__ import annotations

import numpy as np

__all__ = ["parse_numbers", "parse_rows"]

_POW10 = 10.0 ** np.arange(23)  # every one exact in float64: 10**22 = 2**22 * 5**22, 5**22 < 2**53
_SIGNED_POW10 = np.concatenate([_POW10, -_POW10])  # [k + 23]: -10**k, for negative numbers
_MAX_DIGITS = 15  # a 15-digit integer is exact in float64 (10**15 < 2**53)
_CHUNK = 1 << 18  # bytes parsed at a time (cut after a newline): the temporaries stay in cache
_SLOW_SHARE = 16  # more than 1 token in 16 off the fast path: let loadtxt do the block


def parse_numbers(block: bytes, integer: bool = False) -> np.ndarray | None:
    """Every whitespace-separated token of `block` as a number, in order, as ``block.split()`` sees them.

    Parameters
    ----------
    block : bytes
        ASCII text; space, tab, CR and LF separate tokens.
    integer : bool
        Tokens are ``[+-]digits`` (at most 15 digits), returned as int64.

    Returns
    -------
    ndarray, shape (tokens,) float64 (int64 when `integer`), or None
        None when a token is not a plain decimal number ``[+-]digits[.digits][(e|E)[+-]digits]``,
        a byte other than those is present, or too many tokens need float(): the caller then
        parses the block its usual way. Bit-identical to ``np.array(block.split(), float)``.
    """
    parsed = _chunks(block, integer)
    return None if parsed is None else parsed[0]


def parse_rows(block: bytes, dtype=np.float64) -> np.ndarray | None:
    """A table of numbers, one row per line, as ``np.loadtxt(..., ndmin=2, comments=None)`` gives it.

    Parameters
    ----------
    block : bytes
        Lines of numbers; blank lines are skipped, CRLF ends a line as LF does.
    dtype : float64, int32 or int64

    Returns
    -------
    ndarray, shape (rows, columns) of `dtype`, or None
        None when loadtxt should decide: no number at all, rows of different lengths, a lone
        CR, an integer out of the dtype's range, or whatever `parse_numbers` refuses.
    """
    dtype = np.dtype(dtype)
    integer = dtype.kind in "iu"
    if b"\r" in block:
        u = np.frombuffer(block, dtype=np.uint8)
        cr = np.flatnonzero(u == 13)
        if cr[-1] + 1 == len(u) or np.any(u[cr + 1] != 10):
            return None  # loadtxt refuses a CR that does not end a line: its error, not ours
    parsed = _chunks(block, integer, rows=True)
    if parsed is None:
        return None
    values, per_line = parsed
    per_line = per_line[per_line > 0]
    if len(per_line) == 0 or np.any(per_line != per_line[0]):
        return None
    if integer:
        info = np.iinfo(dtype)
        if len(values) and (values.min() < info.min or values.max() > info.max):
            return None
    return values.reshape(len(per_line), int(per_line[0])).astype(dtype, copy=False)


def _chunks(block: bytes, integer: bool, rows: bool = False):
    """(values, tokens per line or None) of the whole block, a chunk of lines at a time; None if refused."""
    u = np.frombuffer(block, dtype=np.uint8)
    rare = {c for c in b"\t\r+eE" if bytes([c]) in block}  # bytes worth a pass over the chunk only if present
    values, per_line = [], []
    at = 0
    while at < len(u):
        cut = block.find(b"\n", at + _CHUNK)
        stop = len(u) if cut < 0 else cut + 1
        parsed = _chunk(block, u[at:stop], at, integer, rare)
        if parsed is None:
            return None
        values.append(parsed[0])
        if rows:
            per_line.append(_tokens_per_line(u[at:stop], parsed[1]))
        at = stop
    if not values:
        return None
    return np.concatenate(values), (np.concatenate(per_line) if rows else None)


def _chunk(block: bytes, u: np.ndarray, offset: int, integer: bool, rare: set[int]):
    """(values, token starts) of one chunk `u`, a view of `block` at `offset`; None if refused."""
    solid = np.zeros(len(u) + 2, dtype=bool)  # a False on each side, so every token has both edges
    np.greater(u, 32, out=solid[1:-1])
    edges = np.flatnonzero(solid[1:] != solid[:-1])
    start, end = edges[0::2], edges[1::2]  # (t,) first byte of each token, one past its last
    if not _only_separators(u, rare):
        return None
    if len(start) == 0:  # blank lines only
        return np.zeros(0, dtype=np.int64 if integer else np.float64), start
    n_solid = int(end.sum() - start.sum())
    n_digits = int(np.count_nonzero((u - np.uint8(48)) < 10))
    n_signs = int(np.count_nonzero(u == 45)) + (int(np.count_nonzero(u == 43)) if 43 in rare else 0)
    dots = np.flatnonzero(u == 46) if not integer else np.zeros(0, dtype=np.intp)
    exps = np.flatnonzero((u | 32) == 101) if (rare & {69, 101} and not integer) else np.zeros(0, dtype=np.intp)
    if n_digits + n_signs + len(dots) + len(exps) != n_solid:
        return None  # a byte that is no part of a decimal number (of an integer: no '.' or 'e' either)
    first, last = u[start], u[end - 1]
    negative = first == 45  # (t,) bool
    lead = (negative | (first == 43)) if 43 in rare else negative  # (t,) a sign opens the token
    digit_last = (last - np.uint8(48)) < 10
    if not np.all(digit_last if integer else digit_last | (last == 46)):
        return None  # '5e', '+', '1e-' (and an integer's '5.')
    inner = n_signs - int(np.count_nonzero(lead)) if n_signs else 0
    if integer:
        return _integers(u, start, end, lead, negative if n_signs else None, inner)
    mant_end = end.copy()  # (t,) one past the significand: its 'e', or the token's end
    scale = np.zeros(len(start), dtype=np.int64)  # (t,) the power of ten the significand is multiplied by
    n_exp_digits = 0
    if len(exps):
        parsed = _exponents(u, exps, start, end, inner)
        if parsed is None:
            return None
        exp_tok, exp_value, n_exp_digits = parsed
        scale[exp_tok] = exp_value
        mant_end[exp_tok] = exps
    elif inner:
        return None  # a sign inside a token, with no exponent before it
    dot = mant_end  # (t,) the dot, or where it would be: just past the last significand digit
    if len(dots) == len(start) and np.all(dots >= start) and np.all(dots < mant_end):
        dot = dots  # one dot in each significand, as in most tables of decimals: no search
        scale -= mant_end - dots - 1
    elif len(dots):
        dot_tok = np.searchsorted(end, dots, side="right")  # (dots,) the token holding each
        if np.any(np.diff(dot_tok) == 0) or np.any(dots >= mant_end[dot_tok]):
            return None  # two dots, or a dot in the exponent
        dot = mant_end.copy()
        dot[dot_tok] = dots
        scale[dot_tok] -= mant_end[dot_tok] - dots - 1
    n_sig = mant_end - start - lead - (dot < mant_end)  # (t,) digits of each significand
    if n_sig.min() < 1 or int(n_sig.sum()) + n_exp_digits != n_digits:
        return None  # '.', '-.', '.e5'
    words = _words(u)
    frac_len = mant_end - dot - (dot < mant_end)
    values = _run_value(words, dot, dot - start - lead).astype(np.float64) * _POW10[np.minimum(frac_len, 22)]
    values += _run_value(words, mant_end, frac_len)  # exact: both integers, the sum below 2**53
    power = np.minimum(np.abs(scale), 22)
    if n_signs:
        power += 23 * negative
    if scale.max() <= 0:  # one rounding; the sign goes with the power of ten: -(m / p) == m / -p
        values /= _SIGNED_POW10[power]
    else:
        signed = _SIGNED_POW10[power]
        values = np.where(scale >= 0, values * signed, values / signed)
    if n_sig.max() > _MAX_DIGITS or scale.min() < -22 or scale.max() > 22:
        slow = (n_sig > _MAX_DIGITS) | (np.abs(scale) > 22)  # (t,) off Clinger's fast path
        if np.count_nonzero(slow) * _SLOW_SHARE > len(start) + _SLOW_SHARE:
            return None
        for i in np.flatnonzero(slow):  # few: float() rounds correctly, as strtod does
            values[i] = float(block[offset + start[i]:offset + end[i]])
    return values, start


def _integers(u: np.ndarray, start: np.ndarray, end: np.ndarray, lead: np.ndarray, negative, inner: int):
    """(values int64, start) of a chunk whose tokens are [+-]digits; None when one is not or is too long."""
    n_digits = end - start - lead
    if inner or n_digits.min() < 1 or n_digits.max() > _MAX_DIGITS:
        return None
    values = _run_value(_words(u), end, n_digits).view(np.int64)  # below 10**15: the same bits
    if negative is not None:
        np.negative(values, out=values, where=negative)
    return values, start


def _only_separators(u: np.ndarray, rare: set[int]) -> bool:
    """True when the chunk's control bytes (< 32) are LF, tab and CR only: those split() and loadtxt agree on."""
    control = int(np.count_nonzero(u < 32))
    return control == sum(int(np.count_nonzero(u == c)) for c in (10, 9, 13) if c == 10 or c in rare)


def _exponents(u: np.ndarray, exps: np.ndarray, start: np.ndarray, end: np.ndarray, inner: int):
    """(token, exponent, number of exponent digits) of the tokens with an 'e'; None when malformed."""
    tok = np.searchsorted(end, exps, side="right")  # (e,) the token holding each
    before = u[exps - 1]
    if np.any(np.diff(tok) == 0) or np.any(exps == start[tok]) or \
            not np.all(((before - np.uint8(48)) < 10) | (before == 46)):
        return None  # two e's, or an 'e' with no significand before it
    after = u[exps + 1]  # exists: a token does not end with 'e'
    signed = (after == 45) | (after == 43)
    if int(np.count_nonzero(signed)) != inner:
        return None  # a sign neither first nor just after the 'e'
    lo = exps + 1 + signed
    count = end[tok] - lo  # (e,) exponent digits; the bytes are digits: no other sign, dot or 'e' is left there
    if count.min() < 1:
        return None
    value = np.zeros(len(exps), dtype=np.int64)
    for j in range(4):  # 4 digits are far past 10**22; longer exponents go to float()
        more = j < count
        value = np.where(more, value * 10 + u[np.minimum(lo + j, len(u) - 1)] - 48, value)
    value = np.where(count > 4, 10**6, value)
    value = np.where(after == 45, -value, value)
    return tok, value, int(count.sum())


def _words(u: np.ndarray) -> np.ndarray:
    """words[e] is u[e-8:e] read as one little-endian uint64 (unaligned view of a padded copy), e in 0..n."""
    padded = np.full(len(u) + 16, 48, dtype=np.uint8)  # bytes outside the chunk are masked off anyway
    padded[8:-8] = u
    return np.ndarray((len(u) + 9,), dtype="<u8", buffer=padded, strides=(1,))


def _run_value(words: np.ndarray, stop: np.ndarray, length: np.ndarray) -> np.ndarray:
    """The integer spelt by the digits u[stop - length:stop] of each token, (t,) uint64; length <= 16."""
    longest = int(length.max())
    value = _eight_digits(words[stop], np.minimum(length, 8) if longest > 8 else length)
    long = np.flatnonzero(length > 8) if longest > 8 else ()
    if len(long):
        high = _eight_digits(words[stop[long] - 8], np.minimum(length[long] - 8, 8))
        value[long] += high * np.uint64(10**8)
    return value


_KEEP = np.array([0] + [(0x0F0F0F0F0F0F0F0F >> (8 * (8 - k))) << (8 * (8 - k)) for k in range(1, 9)], dtype=np.uint64)


def _eight_digits(word: np.ndarray, length: np.ndarray) -> np.ndarray:
    """The last `length` (<= 8) ASCII digits of each little-endian word as an integer (SWAR)."""
    x = word & _KEEP[length]  # the digits' low nibbles; bytes before the run become leading zeros
    x = (x * np.uint64(10 * 256 + 1)) >> np.uint64(8)  # byte pairs -> 2-digit numbers
    x = ((x & np.uint64(0x00FF00FF00FF00FF)) * np.uint64(100 * 2**16 + 1)) >> np.uint64(16)
    return ((x & np.uint64(0x0000FFFF0000FFFF)) * np.uint64(10000 * 2**32 + 1)) >> np.uint64(32)


def _tokens_per_line(u: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Tokens on each LF-ended line of the chunk (and a last line without one)."""
    newlines = np.flatnonzero(u == 10)
    lines = len(newlines) + (len(u) > 0 and u[-1] != 10)
    width = len(start) // lines if lines else 0
    if width and width * lines == len(start):  # as in a table: is each line `width` tokens?
        ends = newlines[:lines - 1]  # the line ends between tokens width-1 and width, 2 width-1 and 2 width, ...
        if np.all(start[width - 1:-1:width] < ends) and np.all(start[width::width] > ends):
            return np.full(lines, width)
    before = np.searchsorted(start, newlines)  # (lines,) tokens that start before each line end
    if len(before) < lines:
        before = np.append(before, len(start))
    return np.diff(before, prepend=0)
