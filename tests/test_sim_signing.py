"""``asd-mav sim --signing-key FILE``: the SITL subprocess and the companion sign with the same key.

Real processes, real loopback UDP (``run_sim`` binds a kernel-chosen free port and tells the SITL), lockstep,
a 1 s hover. Checked: the flight completes; both sides' signing counters (the companion's in the summary,
the SITL's in its own MCAP ``/events``) show accepted signed frames and no rejection; both logs name the
same key fingerprint; the key is in neither MCAP file, raw or hex, in the file's bytes or in any record
decompressed. A mismatched key on the SITL side stops everything before arming (each side rejects the other:
both really verify).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader
from sitl_helpers import read_mcap

from asd_mav.cli import main
from asd_mav.companion.app import Outcome
from asd_mav.companion.setup import make_plan
from asd_mav.companion.sim import SimOptions, run_sim
from asd_mav.mcaplog.writer import SessionLog
from asd_mav.signing import SigningKey, write_signing_key

pytestmark = pytest.mark.slow


def key_forms(key: SigningKey) -> dict[str, bytes]:
    k = key.secret
    return {"raw": k, "hex": k.hex().encode(), "HEX": k.hex().upper().encode()}


def key_hits(path: Path, key: SigningKey) -> list[str]:
    """Where a form of ``key`` occurs: ``file:<form>`` in the raw file bytes, ``<Record>:<form>`` in a record
    (chunks decompressed, every field of every record)."""
    forms = key_forms(key)
    data = path.read_bytes()
    hits = [f"file:{name}" for name, form in forms.items() if form in data]
    with open(path, "rb") as f:
        for rec in StreamReader(f, skip_magic=False).records:
            blob = b"".join(
                v if isinstance(v, bytes | bytearray) else repr(v).encode()
                for v in (getattr(rec, fld.name) for fld in dataclasses.fields(rec))
            )
            hits += [f"{type(rec).__name__}:{name}" for name, form in forms.items() if form in blob]
    return hits


def session_meta(path: Path) -> dict[str, str]:
    with open(path, "rb") as f:
        return {m.name: m.metadata for m in make_reader(f).iter_metadata()}["session"]


def sitl_signing_counts(path: Path) -> dict[str, int]:
    ev = [m for _, m in read_mcap(path, ["/events"])["/events"] if m["kind"] == "signing"]
    assert len(ev) == 1, "the SITL logs its signing counters once, at exit"
    counts: dict[str, int] = ev[0]["fields"]
    return counts


def new_key(path: Path) -> SigningKey:
    key = SigningKey(os.urandom(32), "test")
    write_signing_key(path, key)
    return key


def test_the_key_scan_finds_a_logged_key_which_the_raw_bytes_alone_would_miss(tmp_path: Path) -> None:
    """Control for the scan below: a key written into a (compressed) message is found, decompressed."""
    key = new_key(tmp_path / "k.hex")
    log = tmp_path / "leak.mcap"
    with SessionLog(log, metadata={"note": "no key here"}) as s:
        for i in range(200):
            s.write("/leak", {"i": i, "k": key.secret.hex(), "pad": "x" * 50})
    hits = key_hits(log, key)
    assert "Message:hex" in hits
    assert "file:hex" not in hits  # compressed: why the records are scanned too
    assert key_hits(log, SigningKey(os.urandom(32))) == []


def test_sim_with_a_signing_key_signs_both_sides_and_logs_no_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    key_file = tmp_path / "link.key"
    key = new_key(key_file)
    out = tmp_path / "logs"
    argv = ["sim", "--signing-key", str(key_file), "--duration-s", "1", "--seed", "1", "--out", str(out)]
    rc = main([*argv, "--json"])
    summary = json.loads(capsys.readouterr().out)
    assert rc == 0 and summary["outcome"] == "completed", summary["text"]
    assert summary["sitl_returncode"] == 0
    sig = summary["signing"]
    assert sig["key_fingerprint"] == key.fingerprint
    comp = sig["companion"]
    assert comp["rejected"] == 0 and comp["unsigned"] == 0
    assert comp["accepted"] > summary["steps"]  # every HIGHRES_IMU (and more) came signed and checked out
    assert comp["signed_out"] > summary["steps"]  # every setpoint went out signed
    comp_log, sitl_log = Path(summary["companion_log"]), Path(summary["sitl_log"])
    sitl = sitl_signing_counts(sitl_log)
    assert sitl["rejected"] == 0 and sitl["unsigned"] == 0 and sitl["bad_signature"] == 0, sitl
    assert sitl["accepted"] > summary["steps"]  # the companion's setpoints came signed and checked out
    assert sitl["signed_out"] > summary["steps"]
    # the companion's own counters are in its log too, and the same as in the summary
    ev = [m for _, m in read_mcap(comp_log, ["/events"])["/events"] if m["kind"] == "signing"]
    assert [e["fields"] for e in ev] == [comp]
    for log in (comp_log, sitl_log):
        assert session_meta(log)["signing_key_fingerprint"] == key.fingerprint, log
        assert key_hits(log, key) == [], log


def never_armed(sitl_log: Path) -> bool:
    truth = read_mcap(sitl_log, ["/sitl/truth"])["/sitl/truth"]
    return bool(truth) and not any(m["armed"] for _, m in truth)


def test_sim_with_a_different_key_on_the_sitl_is_refused_by_the_companion(tmp_path: Path) -> None:
    """The companion signs with A, the SITL with B (``sitl_args`` come last, so the SITL's argparse takes
    B): the companion rejects every frame of the SITL, so it never takes it for an autopilot, never sends, and
    the vehicle never arms."""
    a, b = tmp_path / "a.key", tmp_path / "b.key"
    new_key(a)
    new_key(b)
    plan = make_plan(scenario="hover", duration_s=1.0)
    opts = SimOptions(tmp_path, seed=1, signing_key=a, sitl_args=("--signing-key", str(b)), max_wall_s=3.0)
    res = run_sim(plan, opts)
    assert res.companion.outcome is not Outcome.COMPLETED and res.companion.steps == 0
    c = res.signing_counts
    assert c is not None and c["accepted"] == 0 and c["bad_signature"] > 10 and c["signed_out"] == 0, c
    stats = read_mcap(res.sitl_log, ["/sitl/stats"])["/sitl/stats"]
    assert stats[-1][1]["datagrams_in"] == 0
    assert sitl_signing_counts(res.sitl_log)["accepted"] == 0
    assert never_armed(res.sitl_log)


def test_an_unsigned_companion_is_refused_by_the_signed_sitl(tmp_path: Path) -> None:
    """Only the SITL has the key: the companion (not verifying) hears it, but everything it sends is unsigned,
    so the SITL rejects it all (counted ``unsigned``), answers nothing and never arms."""
    a = tmp_path / "a.key"
    new_key(a)
    plan = make_plan(scenario="hover", duration_s=1.0)
    res = run_sim(plan, SimOptions(tmp_path, seed=1, sitl_args=("--signing-key", str(a)), max_wall_s=3.0))
    assert res.companion.outcome is not Outcome.COMPLETED
    assert res.signing_counts is None
    sitl = sitl_signing_counts(res.sitl_log)
    assert sitl["accepted"] == 0 and sitl["unsigned"] > 10 and sitl["signed_out"] > 10, sitl
    assert never_armed(res.sitl_log)
