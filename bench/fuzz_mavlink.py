"""Fuzz the SITL process and the companion with hostile MAVLink datagrams; print what each counted/dropped.

    .venv/bin/python bench/fuzz_mavlink.py [--target sitl|companion|both] [-n 100000] [--seed 1]

**SITL**: the real ``python -m sitl_plant --lockstep`` process, armed in OFFBOARD on the ground (thrust 0.30,
below hover), every HIGHRES_IMU answered by a stamped setpoint from a plain pymavlink peer; after each answer
``--per-sample`` hostile datagrams go out *from the peer's own socket* (an attacker on the link). Reported:
datagrams sent by kind, the SITL's rejection counters (its last ``/sitl/stats``) against the counts expected
from what was sent, lockstep timeouts, samples answered and simulated time advanced during the fuzz, and
whether any rotor ever left the commanded speed (a hostile value reaching an actuator) or the process died.

**Companion**: ``asd_mav.companion`` flying the hover scenario against the lockstep SITL (``run_sim``), while
a thread sends hostile datagrams to its UDP port from another socket (about 2000 a second). Reported: its
outcome, rejected samples by reason against those expected, messages ignored (other systems) and bad bytes,
whether every setpoint it sent was finite and in range, the true tilt during the fuzz, loop latency, and
datagrams the kernel dropped (full receive buffer). ``--past-times``: hostile frames are stamped 0..1 ms
("old") instead of anywhere up to 1000 s (how a forged clock looks; see docs/hardening.md).

Datagrams come from ``asd_mav.testing.fuzz.DatagramFuzzer`` (kinds and expected counters in its docstring).
A crash is the process (SITL) or the run (companion) ending with an exception or a non-zero status.
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader

from asd_mav.companion.app import Companion
from asd_mav.companion.setup import make_plan
from asd_mav.companion.sim import SimOptions, run_sim, stop_process, with_duration
from asd_mav.link import LinkState
from asd_mav.mav import mavlink
from asd_mav.mcaplog import topics as T
from asd_mav.testing.fuzz import DatagramFuzzer, Profile
from asd_mav.testing.netstat import udp_drops

SETPOINT_OUT = T.mavlink_topic("out", "SET_ACTUATOR_CONTROL_TARGET")

C_T = 1.4 * 9.80665 / (4 * 500.0**2)
GROUND_THRUST = 0.30


def read_json_topics(path: Path, topics: list[str]) -> dict[str, list[tuple[int, int, dict[str, Any]]]]:
    """(log_time, publish_time, decoded JSON) per topic."""
    out: dict[str, list[tuple[int, int, dict[str, Any]]]] = {t: [] for t in topics}
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(topics=topics):
            out[ch.topic].append((m.log_time, m.publish_time, json.loads(m.data)))
    return out


class Peer:
    """A minimal companion on a plain socket: answers each HIGHRES_IMU with one stamped setpoint."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.port: int = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, 1, 191)
        self.mav.robust_parsing = True
        self.sitl: tuple[str, int] | None = None
        self.imu = 0
        self.last_imu_us = -1
        self.thrust = 0.0
        self.acks: list[Any] = []
        self.last_hb: Any = None

    def send(self, msg: Any) -> None:
        assert self.sitl is not None
        self.sock.sendto(msg.pack(self.mav), self.sitl)
        self.mav.seq = (self.mav.seq + 1) % 256

    def raw(self, data: bytes) -> None:
        assert self.sitl is not None
        self.sock.sendto(data, self.sitl)

    def pump(self, timeout_s: float) -> list[Any]:
        """One datagram: answer its HIGHRES_IMU; returns its messages."""
        self.sock.settimeout(timeout_s)
        try:
            data, addr = self.sock.recvfrom(65535)
        except TimeoutError:
            return []
        self.sitl = addr
        msgs = [m for m in self.mav.parse_buffer(data) or [] if m.get_type() not in ("BAD_DATA",)]
        for m in msgs:
            t = m.get_type()
            if t == "HIGHRES_IMU":
                self.imu += 1
                self.last_imu_us = m.time_usec
                c = [0.0, 0.0, 0.0, self.thrust, 0, 0, 0, 0]
                self.send(mavlink.MAVLink_set_actuator_control_target_message(m.time_usec, 0, 1, 1, c))
            elif t == "COMMAND_ACK":
                self.acks.append(m)
            elif t == "HEARTBEAT":
                self.last_hb = m
        return msgs

    def wait(self, pred: Any, timeout_s: float) -> Any:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for m in self.pump(0.05):
                if pred(m):
                    return m
        raise TimeoutError("SITL did not answer")

    def command(self, cmd: int, p1: float, p2: float = 0.0, p3: float = 0.0) -> int:
        self.send(mavlink.MAVLink_command_long_message(1, 1, cmd, 0, p1, p2, p3, 0, 0, 0, 0))
        ack = self.wait(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd, 10)
        return int(ack.result)


def fuzz_sitl(n: int, seed: int, per_sample: int, out: Path) -> dict[str, Any]:
    peer = Peer()
    log = out / "fuzz-sitl.mcap"
    cmd = [sys.executable, "-m", "sitl_plant", "--udp", str(peer.port), "--lockstep", "--seed", str(seed),
           "--lockstep-timeout-ms", "2000", "--log", str(log)]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    sent: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    fuzzer = DatagramFuzzer(np.random.default_rng(seed), Profile.SITL, peer_ids=(1, 191))
    try:
        peer.wait(lambda m: m.get_type() == "HEARTBEAT", 20)
        assert peer.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 105, 2000) == 0
        peer.send(mavlink.MAVLink_set_actuator_control_target_message(0, 0, 1, 1, [0.0] * 8))
        peer.wait(lambda m: m.get_type() == "HIGHRES_IMU" and m.time_usec >= 600_000, 20)
        assert peer.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
        assert peer.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6) == 0
        peer.thrust = GROUND_THRUST
        peer.wait(lambda m: m.get_type() == "HIGHRES_IMU", 10)
        t0_us, imu0, wall0 = peer.last_imu_us, peer.imu, time.monotonic()
        done = 0
        while done < n:
            before = peer.imu
            while peer.imu == before:
                if not peer.pump(5.0) and proc.poll() is not None:
                    raise RuntimeError("SITL died")
            for _ in range(per_sample):
                d = fuzzer.next()
                peer.raw(d.data)
                sent.update(d.expect)
                kinds[d.kind.value] += 1
                done += 1
        wall = time.monotonic() - wall0
        t1_us, imu1 = peer.last_imu_us, peer.imu
        peer.wait(lambda m: m.get_type() == "HEARTBEAT", 10)
        hb = peer.last_hb
        alive = proc.poll() is None
    finally:
        rc = stop_process(proc)  # type: ignore[arg-type]
        err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
        peer.sock.close()
    topics = read_json_topics(log, [T.SITL_STATS, T.SITL_TRUTH])
    stats = topics[T.SITL_STATS][-1][2]
    w_cmd = math.sqrt(GROUND_THRUST * 40.0 / (4 * C_T))
    w = np.array(
        [
            m["rotor_speed_rad_s"]
            for _l, p, m in topics[T.SITL_TRUTH]
            if t0_us * 1000 + 1e9 <= p <= t1_us * 1000
        ]
    )
    return {
        "datagrams": n,
        "sent_by_kind": dict(sorted(kinds.items())),
        "expected_counts": dict(sorted(sent.items())),
        "sitl_rejected": stats["rejected"],
        "counts_match": {
            r: stats["rejected"].get(r, 0) == sent[r]
            for r in ("non_finite", "out_of_range", "wrong_target", "unknown_peer")
        },
        "alive_at_end": alive,
        "exit_status": rc,
        "crashes": 0 if (alive and rc == 0) else 1,
        "stderr_tail": err[-300:] if rc != 0 else "",
        "lockstep_timeouts": stats["lockstep_timeouts"],
        "samples_answered_during_fuzz": imu1 - imu0,
        "sim_s_during_fuzz": (t1_us - t0_us) / 1e6,
        "wall_s": wall,
        "still_armed_offboard": bool(hb.base_mode & 128) and hb.custom_mode == 6 << 16,
        "rotor_speed_max_dev_rad_s": float(np.abs(w - w_cmd).max()) if len(w) else math.nan,
        "rotor_speed_finite": bool(np.all(np.isfinite(w))),
        "truth_samples_checked": len(w),
    }


def fuzz_companion(n: int, seed: int, out: Path, past_times: bool) -> dict[str, Any]:
    plan = with_duration(make_plan(scenario="hover"), 600.0)
    sent: Counter[str] = Counter()
    kinds: Counter[str] = Counter()
    state: dict[str, Any] = {}

    def fuzz(comp: Companion) -> None:
        link = comp.link
        deadline = time.monotonic() + 60
        while link.state is not LinkState.ACTIVE and time.monotonic() < deadline:
            time.sleep(0.01)
        time.sleep(1.0)  # into the hover
        port = link.transport.local_address[1]  # type: ignore[attr-defined]
        times = (0, 1000) if past_times else (0, 10**9)
        fuzzer = DatagramFuzzer(
            np.random.default_rng(seed), Profile.COMPANION, peer_ids=(1, 1), time_us_range=times
        )
        state["t0_us"], state["steps0"], w0 = link.sim_time_us, comp.steps, time.monotonic()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for i in range(n):
                d = fuzzer.next()
                s.sendto(d.data, ("127.0.0.1", port))
                sent.update(d.expect)
                kinds[d.kind.value] += 1
                if i % 4 == 3:
                    time.sleep(0.002)
        state["t1_us"], state["steps1"], state["wall_s"] = link.sim_time_us, comp.steps, time.monotonic() - w0
        time.sleep(0.5)
        state["kernel_drops"] = udp_drops(port)
        comp.request_stop()

    def start(comp: Companion) -> None:
        th = threading.Thread(target=fuzz, args=(comp,), daemon=True)
        state["thread"] = th
        th.start()

    crash = ""
    try:
        res = run_sim(plan, SimOptions(out, seed=seed, max_wall_s=max(120.0, n / 500)), on_companion=start)
    except Exception as exc:  # a crash of the companion is what this looks for
        crash = f"{type(exc).__name__}: {exc}"
        return {"datagrams": n, "crashes": 1, "crash": crash}
    c = res.companion
    comp_log = read_json_topics(
        res.companion_log, [SETPOINT_OUT, T.CONTROLLER]
    )
    ctl = np.array([m["controls"][:4] for _l, _p, m in comp_log[SETPOINT_OUT]],
                   dtype=float)  # fmt: skip
    sane = bool(
        np.all(np.isfinite(ctl))
        and np.all(np.abs(ctl[:, :3]) <= 1)
        and np.all((ctl[:, 3] >= 0) & (ctl[:, 3] <= 1))
    )
    sitl_topics = read_json_topics(res.sitl_log, [T.SITL_TRUTH, T.SITL_STATS])
    truth = sitl_topics[T.SITL_TRUTH]
    sitl_stats = sitl_topics[T.SITL_STATS][-1][2] if sitl_topics[T.SITL_STATS] else {}
    ctrl_t = [p for _l, p, _m in comp_log[T.CONTROLLER]]
    rej = c.rejected
    return {
        "datagrams": n,
        "sent_by_kind": dict(sorted(kinds.items())),
        "expected_counts": dict(sorted(sent.items())),
        "companion_rejected": rej,
        "counts_match": {
            r: sum(v for k, v in rej.items() if k.endswith(":" + r)) == sent[r]
            for r in ("non_finite", "out_of_range")
        },
        "kernel_udp_drops": state.get("kernel_drops"),
        "outcome": c.outcome.value,
        "text": c.text,
        "crashes": 0 if res.sitl_returncode == 0 and c.outcome.value in ("completed", "stopped") else 1,
        "setpoints_sent": len(ctl),
        "setpoints_all_finite_in_range": sane,
        "steps_during_fuzz": state.get("steps1", 0) - state.get("steps0", 0),
        "controller_times_increasing": bool(np.all(np.diff(ctrl_t) > 0)),
        "fuzz_wall_s": state.get("wall_s"),
        "max_tilt_deg_whole_flight": float(
            np.degrees(np.abs([m["euler_rad"][:2] for _l, _p, m in truth])).max()
        ),
        "first_tilt_over_5deg_sim_s": next(
            (p / 1e9 for _l, p, m in truth if max(abs(m["euler_rad"][0]), abs(m["euler_rad"][1])) > 0.0873),
            None,
        ),
        "fuzz_sim_window_s": [state.get("t0_us", 0) / 1e6, state.get("t1_us", 0) / 1e6],
        "sitl_lockstep_timeouts": sitl_stats.get("lockstep_timeouts"),
        "sitl_realtime_overruns": sitl_stats.get("realtime_overruns"),
        "latency_us": {"p50": c.latency.p50_us, "p99": c.latency.p99_us, "max": c.latency.max_us},
        "deadline_misses": c.latency.deadline_misses,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--target", choices=("sitl", "companion", "both"), default="both")
    ap.add_argument("-n", type=int, default=100_000, help="datagrams per target (100000)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--per-sample", type=int, default=2, help="SITL: hostile datagrams after each answer (2)")
    ap.add_argument(
        "--past-times",
        action="store_true",
        help="companion: hostile frames carry times in the past (0..1 ms) instead of anywhere up to 1000 s",
    )
    ap.add_argument("--out", type=Path, help="folder for the logs (default: a temporary one)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="fuzz-"))
    out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {"out": str(out)}
    if args.target in ("sitl", "both"):
        report["sitl"] = fuzz_sitl(args.n, args.seed, args.per_sample, out)
        if not args.json:
            print("SITL:", json.dumps(report["sitl"], indent=1), flush=True)
    if args.target in ("companion", "both"):
        report["companion"] = fuzz_companion(args.n, args.seed, out, args.past_times)
        if not args.json:
            print("companion:", json.dumps(report["companion"], indent=1), flush=True)
    if args.json:
        print(json.dumps(report))
    crashes = sum(r.get("crashes", 0) for k, r in report.items() if k != "out")
    return 0 if crashes == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
