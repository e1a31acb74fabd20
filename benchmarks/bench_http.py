"""The web server under load: does it slow the queue, and what does the daemon's main process weigh?

    flock /work/coord/bench.lock python benchmarks/bench_http.py [--jobs 200] [--interval 0.3]
        [--pollers 20] [--streams 5]

Two runs of the same flood, one after the other, each with a fresh queue and a fresh
`gatekeeper watch --http` child process on the built-in simulated printer (sim://): --jobs small
models (boxes of distinct sizes, every other one open at the top so it is held) are dropped
into incoming/ one every --interval seconds (temp name, then rename). One run has no
clients, the other (first in every second pair, so order effects cancel) has --pollers clients that GET /api/queue and /api/printer once a second
and --streams clients that follow /api/events and re-read /api/queue on each event, 150 ms
debounced, as the page does. The clients run in a separate process at nice 19 (on the
printer's host they would be browsers on other machines; niced, they still take this
machine's spare cycles). Loopback only; every loop ends at a deadline.

Prints, for each run: drop-to-verdict p50/p95/max (s), from each file's rename to the journal's
first held/ready/released/failed transition; the daemon main process's peak RSS (VmHWM, MB;
the analysis worker is a separate process) and its CPU seconds (the web server's cost in
a figure the machine's other load barely moves); the clients' requests, errors and p95 response
time; the load average at the start and the end. Then the ratio of the two p95s.
"""

from __future__ import annotations

import argparse
import http.client
import io
import json
import multiprocessing
import os
import signal
import socket
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

VERDICTS = ("held", "ready", "released", "failed")
DEADLINE_S = 1800.0  # a run that has not finished by then is reported unfinished


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _models(count: int) -> list[tuple[str, bytes]]:
    import trimesh

    from gatekeeper.samples import leaky_box

    out = []
    for k in range(count):
        size = (12.0 + (k % 17) * 0.5, 10.0 + (k // 17) * 0.5, 6.0 + (k % 5))
        mesh = leaky_box(size) if k % 2 else trimesh.creation.box(extents=size)
        if not k % 2:
            mesh.apply_translation(mesh.extents / 2.0)
        data = io.BytesIO()
        mesh.export(data, file_type="stl")
        out.append((f"job{k:03d}", data.getvalue()))
    return out


def _config(root: Path, port: int) -> Path:
    path = root.parent / "bench.toml"
    path.write_text(f'queue = "{root}"\n[printer]\nport = "sim://bench"\nrequire_clear = false\n'
                    f'[resolution]\nlayer_height_mm = 0.5\nxy_mm = 0.5\n'
                    f'[watch]\nsettle_s = 0.2\npairing_wait_s = 0.5\npoll_s = 0.05\n'
                    f'[http]\nlisten = "127.0.0.1:{port}"\n')
    return path


def _rss_mb(pid: int) -> tuple[float, float]:
    """(VmRSS, VmHWM) of a process, MB."""
    fields = {}
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            key, _, value = line.partition(":")
            fields[key] = value
    return int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds a process has used (its own threads; not its children)."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _get(conn: http.client.HTTPConnection, path: str) -> float:
    start = time.perf_counter()
    conn.request("GET", path)
    response = conn.getresponse()
    response.read()
    if response.status != 200:
        raise RuntimeError(f"{path}: {response.status}")
    return time.perf_counter() - start


def _poller(port: int, stop: threading.Event, stats: list) -> None:
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    while not stop.is_set():
        due = time.monotonic() + 1.0
        for path in ("/api/queue", "/api/printer"):
            try:
                stats.append(_get(conn, path))
            except Exception:  # noqa: BLE001 - counted, and the client reconnects like a browser
                stats.append(None)
                conn.close()
                conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
        stop.wait(max(0.0, due - time.monotonic()))
    conn.close()


def _follower(port: int, stop: threading.Event, stats: list) -> None:
    stream = socket.create_connection(("127.0.0.1", port), timeout=1.0)
    stream.sendall(f"GET /api/events HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    pending_since = None
    while not stop.is_set():
        try:
            chunk = stream.recv(65536)
            if not chunk:
                break
            if b"event: queue" in chunk and pending_since is None:
                pending_since = time.monotonic()
        except socket.timeout:
            pass
        if pending_since is not None and time.monotonic() - pending_since >= 0.15:
            pending_since = None
            try:
                stats.append(_get(conn, "/api/queue"))
            except Exception:  # noqa: BLE001
                stats.append(None)
                conn.close()
                conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
    stream.close()
    conn.close()


def _clients(port: int, pollers: int, streams: int, stop_path: str, out_path: str) -> None:
    """The client process: threads until the stop file appears (or the deadline)."""
    os.nice(19)
    stop, stats = threading.Event(), []
    threads = [threading.Thread(target=_poller, args=(port, stop, stats), daemon=True) for _ in range(pollers)]
    threads += [threading.Thread(target=_follower, args=(port, stop, stats), daemon=True) for _ in range(streams)]
    for thread in threads:
        thread.start()
    deadline = time.monotonic() + DEADLINE_S
    while not os.path.exists(stop_path) and time.monotonic() < deadline:
        time.sleep(0.2)
    stop.set()
    for thread in threads:
        thread.join(10)
    times = sorted(t for t in stats if t is not None)
    Path(out_path).write_text(json.dumps({"requests": len(stats), "errors": sum(t is None for t in stats),
                                          "p95_s": times[int(0.95 * (len(times) - 1))] if times else None}))


def _verdicts(journal: Path) -> dict[str, float]:
    """name -> time of its first verdict transition."""
    db = sqlite3.connect(f"file:{journal}?mode=ro", uri=True, timeout=30)
    try:
        rows = db.execute("SELECT jobs.name, MIN(t.at) FROM transitions t JOIN jobs ON jobs.id = t.job_id "
                          f"WHERE t.to_state IN ({','.join('?' * len(VERDICTS))}) GROUP BY jobs.id",
                          VERDICTS).fetchall()
    finally:
        db.close()
    return dict(rows)


def run(models, interval: float, pollers: int, streams: int) -> dict:
    work = Path(tempfile.mkdtemp(prefix="gk-bench-http-"))
    root = work / "queue"
    from gatekeeper.daemon.queue import Queue

    Queue(root).close()
    port = _free_port()
    load_start = os.getloadavg()
    daemon = subprocess.Popen([sys.executable, "-m", "gatekeeper", "watch", "--config", str(_config(root, port)),
                               "--quiet"], stdout=subprocess.DEVNULL, stderr=open(work / "daemon.log", "wb"))
    deadline = time.monotonic() + 120
    while True:  # serving, the worker warm and the printer connected (the daemon starts them in that order)
        try:
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=2)
            conn.request("GET", "/api/printer")
            if json.loads(conn.getresponse().read())["gatekeeper"]["connected"]:
                break
        except (OSError, ValueError, KeyError):
            pass
        if time.monotonic() > deadline or daemon.poll() is not None:
            raise RuntimeError(f"the daemon did not start: {(work / 'daemon.log').read_text()[-2000:]}")
        time.sleep(0.2)
    clients = None
    stop_path, out_path = str(work / "stop"), str(work / "clients.json")
    if pollers or streams:
        clients = multiprocessing.get_context("spawn").Process(target=_clients,
                                                               args=(port, pollers, streams, stop_path, out_path))
        clients.start()
        time.sleep(2.0)  # every client connected and polling before the first drop
    dropped, peak = {}, 0.0
    incoming = root / "incoming"
    for name, data in models:
        temp = incoming / f".{name}.part"
        temp.write_bytes(data)
        os.replace(temp, incoming / f"{name}.stl")
        dropped[name] = time.time()
        peak = max(peak, _rss_mb(daemon.pid)[0])
        time.sleep(interval)
    deadline = time.monotonic() + DEADLINE_S
    while len(judged := _verdicts(root / "journal.sqlite3")) < len(models) and time.monotonic() < deadline:
        peak = max(peak, _rss_mb(daemon.pid)[0])
        time.sleep(0.5)
    rss, hwm = _rss_mb(daemon.pid)
    cpu = _cpu_s(daemon.pid)
    if clients is not None:
        Path(stop_path).touch()
        clients.join(60)
    daemon.send_signal(signal.SIGTERM)
    daemon.wait(60)
    latencies = sorted(judged[n] - dropped[n] for n in judged if n in dropped)
    figures = {"jobs": len(models), "judged": len(latencies), "p50_s": statistics.median(latencies),
               "p95_s": latencies[int(0.95 * (len(latencies) - 1))], "max_s": latencies[-1],
               "rss_mb": round(rss, 1), "peak_rss_mb": round(max(peak, hwm), 1), "main_cpu_s": round(cpu, 1),
               "loadavg_start": [round(x, 2) for x in load_start],
               "loadavg_end": [round(x, 2) for x in os.getloadavg()]}
    if clients is not None and os.path.exists(out_path):
        figures["clients"] = json.loads(Path(out_path).read_text())
    return figures


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=200)
    parser.add_argument("--interval", type=float, default=0.3, help="seconds between drops")
    parser.add_argument("--pollers", type=int, default=20)
    parser.add_argument("--streams", type=int, default=5)
    parser.add_argument("--pairs", type=int, default=1, help="runs without then with clients, alternating")
    args = parser.parse_args(argv)
    models = _models(args.jobs)
    print(f"{args.jobs} jobs, one every {args.interval} s; {os.cpu_count()} cores", flush=True)
    ratios, peaks = [], []
    for pair in range(args.pairs):
        runs = {}
        for clients in ((False, True) if pair % 2 == 0 else (True, False)):  # alternate: order effects cancel
            runs[clients] = run(models, args.interval, *((args.pollers, args.streams) if clients else (0, 0)))
            label = f"with {args.pollers} pollers + {args.streams} event streams" if clients else "without clients"
            print(f"pair {pair + 1} {label}:", json.dumps(runs[clients]), flush=True)
        quiet, loaded = runs[False], runs[True]
        ratios.append(loaded["p95_s"] / quiet["p95_s"])
        peaks.append(loaded["peak_rss_mb"])
        print(f"pair {pair + 1}: p95 drop-to-verdict {quiet['p95_s']:.2f} s without clients, {loaded['p95_s']:.2f} s "
              f"with them ({ratios[-1]:.2f}x; target at most 1.25x); daemon main process peak RSS "
              f"{loaded['peak_rss_mb']:.0f} MB with clients (target under 150 MB)", flush=True)
    print(f"ratios {', '.join(f'{r:.2f}' for r in ratios)} (median {statistics.median(ratios):.2f}); "
          f"peak RSS with clients at most {max(peaks):.0f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
