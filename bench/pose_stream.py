"""Pose-stream figures (issue 5), run by `make bench-stream`:

1. Fan-out: the console's app (uvicorn, /ws/pose, LatestHub) in a child process publishes
   frame messages of the real size (31 joints) at 100 Hz. N websocket clients in this
   process read them; one more client completes the handshake and then never reads. Printed:
   per-client rate, send -> receive latency p50/p99 of the reading clients, and what the
   never-reading client's slot skipped. The baseline in the same run: 1 reading client.
2. The UDP outputs: VMC and Live Link JSON, encoded as the sender process does and sent at
   100 Hz by a PoseSender to receivers here: bytes, encoding ms, the show thread's hand-over
   cost, and the rate that arrives (beside the websocket's figures above).
3. The pipeline: the demo show (prepared and cached as `make demo` does) in a child
   `vfs serve --demo --no-viewer`; one client reads for 15 s. Printed: capture -> send and
   capture -> receive p50/p99, and the message rate.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import platform
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _machine() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        cpu = platform.processor() or "unknown CPU"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return f"{cpu}, {os.cpu_count()} cores, load {load:.2f}"


def _publisher_server(port: int, rate_hz: float, data_dir: str) -> None:
    """Child process: the console app with a 100 Hz publisher of real-size frame messages."""
    import uvicorn

    from app.console.console import Console
    from app.console.pose_hub import frame_body, hello_message, message_prefix
    from app.console.server import create_app
    from app.console.settings import Settings
    from estimator.frames import Estimate
    from estimator.skeleton import Skeleton

    J = 31
    skel = Skeleton(tuple(f"j{i}" for i in range(J)), (-1, *range(J - 1)), np.full((J, 3), 0.1))
    console = Console(Settings(data_dir=Path(data_dir)))
    console.hub.hello = hello_message(skel, 0, rate_hz)
    rng = np.random.default_rng(0)

    def publish() -> None:
        period, k, t0 = 1.0 / rate_hz, 0, time.time() + 1.0
        while True:
            due = t0 + k * period
            time.sleep(max(0.0, due - time.time()))
            q = rng.normal(size=(J, 4))
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            joints = rng.normal(size=(J, 3))
            e = Estimate(k, k * period, joints[0], 5, True, 1.2, {"cam0": 0.6}, q, joints, q, joints, 1.0, "a")
            now = time.time()
            console.hub.publish(message_prefix(frame_body(e, 0, now, now)), now)
            k += 1

    threading.Thread(target=publish, daemon=True).start()
    uvicorn.run(create_app(console), host="127.0.0.1", port=port, log_level="error")


async def _reader(url: str, seconds: float, out: list[float], rates: list[float], pub: list[float]) -> None:
    """Read for `seconds`; appends send->receive latencies and this client's message rate."""
    import websockets

    async with websockets.connect(url, max_queue=None) as ws:
        t_end = time.time() + seconds
        n, first, last = 0, 0.0, 0.0
        while time.time() < t_end:
            try:
                text = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except TimeoutError:
                continue
            now = time.time()
            msg = json.loads(text)
            if msg["type"] == "frame":
                out.append(now - msg["send_ts"])
                pub.append(now - msg["estimate_ts"])  # the publisher stamps estimate_ts when it publishes
                first = first or now
                last = now
                n += 1
        rates.append((n - 1) / (last - first) if n > 1 and last > first else 0.0)


def _never_reading_client(port: int) -> socket.socket:
    """A websocket handshake on a raw socket whose receive buffer is then never drained."""
    s = socket.create_connection(("127.0.0.1", port))
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.sendall(
        b"GET /ws/pose HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        b"Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    )
    return s


def fan_out(clients: int, seconds: float, rate_hz: float) -> dict:
    port = _free_port()
    with tempfile.TemporaryDirectory() as tmp:
        proc = mp.get_context("spawn").Process(target=_publisher_server, args=(port, rate_hz, tmp), daemon=True)
        proc.start()
        try:
            deadline = time.time() + 30
            while time.time() < deadline:
                try:
                    socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                    break
                except OSError:
                    time.sleep(0.2)
            stuck = _never_reading_client(port) if clients > 1 else None
            lat: list[float] = []
            rates: list[float] = []
            pub: list[float] = []

            async def run() -> None:
                url = f"ws://127.0.0.1:{port}/ws/pose"
                n_read = clients - 1 if clients > 1 else 1
                await asyncio.gather(*(_reader(url, seconds, lat, rates, pub) for _ in range(n_read)))

            asyncio.run(run())
            if stuck is not None:
                stuck.close()
        finally:
            proc.terminate()
            proc.join(5)
    a = np.array(lat) * 1e3
    b = np.array(pub) * 1e3
    return {
        "publish_to_receive_ms_p50": float(np.percentile(b, 50)),
        "publish_to_receive_ms_p99": float(np.percentile(b, 99)),
        "reading_clients": len(rates),
        "never_reading": 1 if clients > 1 else 0,
        "rate_hz_min": min(rates),
        "rate_hz_mean": float(np.mean(rates)),
        "send_to_receive_ms_p50": float(np.percentile(a, 50)),
        "send_to_receive_ms_p99": float(np.percentile(a, 99)),
    }


def pipeline_latency(seconds: float) -> dict:
    from app.pose_listener import listen

    port, viewer = _free_port(), _free_port()
    env = os.environ | {
        "VFS_PORT": str(port),
        "VFS_VIEWER_PORT": str(viewer),
        "VFS_HOST": "127.0.0.1",
        "VFS_NO_TOKEN": "1",
    }
    env.setdefault("VFS_DATA_DIR", tempfile.mkdtemp(prefix="vfs-bench-"))
    cmd = [sys.executable, "-m", "app.cli", "serve", "--demo", "--no-viewer"]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert proc.stdout is not None
        for line in proc.stdout:  # wait until the demo show runs (first time: renders its footage)
            if "demo show" in line and "running" in line:
                break
        else:
            raise RuntimeError("vfs serve --demo exited before its show ran")
        time.sleep(10.0)  # past the start (the first seconds run slower), into the steady show
        # One report window as long as the run: the figures cover all of it.
        figures = listen(f"ws://127.0.0.1:{port}/ws/pose", None, seconds, lambda _: None, every_s=seconds * 2)
        if not figures:
            raise RuntimeError("no frame messages arrived from the demo show")
        return figures
    finally:
        proc.terminate()
        proc.wait(10)


def udp_outputs(seconds: float, rate_hz: float) -> dict[str, dict[str, float]]:
    """VMC and Live Link JSON as a show sends them: per frame, the cost of encoding (in this
    process, the sender process's work) and of handing the frame over (the show thread's);
    and a PoseSender at `rate_hz` to receivers on loopback, the rate that arrives."""
    from app.cache import cached_body
    from app.console.outputs import OutputTarget, PoseSender, livelink_json, vmc_bundle
    from app.console.settings import get_settings
    from app.pose_listener import listen_livelink, listen_vmc
    from estimator.body import Phenotype
    from estimator.frames import Estimate
    from estimator.humanoid import HumanoidRig
    from estimator.skeleton import forward_kinematics, matrix_from_quat_wxyz

    body, _ = cached_body(get_settings().cache_dir, Phenotype())
    sk = body.skeleton
    rig = HumanoidRig.of(sk)
    rng = np.random.default_rng(3)
    q = rng.normal(size=(sk.num_joints, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    root = np.array([1.0, 0.9, 2.0])
    _, joints = forward_kinematics(sk, matrix_from_quat_wxyz(q)[None], root[None])
    est = Estimate(0, 0.0, root, 0, True, 1.0, {}, q, joints[0], q, joints[0], 0.0, "a")
    out: dict[str, dict[str, float]] = {}
    for protocol, encode in (
        ("vmc", lambda: vmc_bundle(rig, sk, q, root, 0.0)),
        ("livelink", lambda: livelink_json(rig, sk, q, root, "vfs", 0.0)),
    ):
        encode()
        t = time.perf_counter()
        n = 200
        for _ in range(n):
            size = len(encode())
        encode_ms = (time.perf_counter() - t) / n * 1e3
        port = _free_port()
        got: list[float] = []
        listen = listen_vmc if protocol == "vmc" else listen_livelink
        receiver = threading.Thread(
            target=listen,
            args=(f"127.0.0.1:{port}", seconds + 2.0, lambda _: None, lambda t_, j, seen=got: seen.append(time.time())),
            daemon=True,
        )
        receiver.start()
        time.sleep(0.5)
        sender = PoseSender([OutputTarget(protocol=protocol, host="127.0.0.1", port=port)], sk)
        handed = []
        start = time.time()
        for k in range(int(seconds * rate_hz)):
            due = start + k / rate_hz
            time.sleep(max(0.0, due - time.time()))
            a = time.perf_counter()
            sender.offer(est, k / rate_hz)
            handed.append(time.perf_counter() - a)
        time.sleep(0.5)
        sender.close()
        receiver.join()
        arrived = [x for x in got if start <= x]
        span = (arrived[-1] - arrived[0]) if len(arrived) > 1 else float("nan")
        out[protocol] = {
            "bytes": float(size),
            "encode_ms": encode_ms,
            "offer_us_p50": float(np.percentile(handed, 50)) * 1e6,
            "offer_us_p99": float(np.percentile(handed, 99)) * 1e6,
            "received_hz": (len(arrived) - 1) / span if len(arrived) > 1 else 0.0,
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--skip-pipeline", action="store_true")
    args = ap.parse_args()
    print(f"machine: {_machine()}")
    base = fan_out(1, args.seconds, args.rate)
    many = fan_out(args.clients, args.seconds, args.rate)
    print(f"\nfan-out at {args.rate:g} Hz for {args.seconds:g} s (server in a child process, clients here)")
    print(f"{'clients':>28} | rate min/mean (Hz) | send->receive p50 / p99 | publish->receive p50 / p99 (ms)")
    for label, r in (("1 reading (baseline)", base), (f"{args.clients - 1} reading + 1 never reading", many)):
        print(
            f"{label:>28} | {r['rate_hz_min']:7.1f} / {r['rate_hz_mean']:6.1f} | "
            f"{r['send_to_receive_ms_p50']:10.2f} / {r['send_to_receive_ms_p99']:6.2f} | "
            f"{r['publish_to_receive_ms_p50']:13.2f} / {r['publish_to_receive_ms_p99']:6.2f}"
        )
    udp = udp_outputs(args.seconds, args.rate)
    print(f"\nUDP pose outputs at {args.rate:g} Hz for {args.seconds:g} s (a PoseSender process, receivers here)")
    print(f"{'protocol':>10} | bytes | encode ms (sender) | hand-over us p50 / p99 (show thread) | received Hz")
    for protocol, r in udp.items():
        print(
            f"{protocol:>10} | {r['bytes']:5.0f} | {r['encode_ms']:18.3f} | {r['offer_us_p50']:14.1f} / "
            f"{r['offer_us_p99']:6.1f} | {r['received_hz']:6.1f}"
        )
    if not args.skip_pipeline:
        p = pipeline_latency(20.0)
        print("\nthe demo show (vfs serve --demo --no-viewer, posture every 4th frame), one client for 20 s")
        print(
            f"rate {p['rate_hz']:.1f} messages/s; capture->send p50 {p['capture_to_send_ms_p50']:.1f} ms, "
            f"p99 {p['capture_to_send_ms_p99']:.1f} ms; send->receive p50 {p['send_to_receive_ms_p50']:.2f} ms, "
            f"p99 {p['send_to_receive_ms_p99']:.2f} ms"
        )
    print(f"\nmachine at the end: {_machine()}")


if __name__ == "__main__":
    main()
