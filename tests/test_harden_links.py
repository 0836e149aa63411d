"""Hardening of the links: fuzzed datagrams get exactly the rejection they must, over UDP too, and attacks
from another process (replay, wrong key, spoofed sender, a 10x flood) do not stop the good traffic."""

from __future__ import annotations

import asyncio
import json
import os
import random
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.links.codec import Kind, decode_header
from companion.links.endpoint import Signer, local_address, open_endpoint
from companion.links.keys import LinkKeys
from companion.links.validate import DatagramValidator, Rejection
from sitl.hardening.linkfuzz import (
    FUZZ_KEY,
    LINKS,
    REPLAY_REASONS,
    LinkFuzzer,
    forged,
    fuzz_endpoint,
    valid_payload,
)

NOW_S = 1_765_000_000.0
KEYS = LinkKeys.single(FUZZ_KEY)
CATEGORIES = sorted({c for link in LINKS.values() for c in LinkFuzzer(link, random.Random(0)).categories})


def _validator(link: str) -> DatagramValidator:
    return DatagramValidator(LINKS[link].config(KEYS))


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=1500), link=st.sampled_from(sorted(LINKS)))
def test_random_bytes_are_rejected_for_the_reason_they_must_be(data: bytes, link: str) -> None:
    v = _validator(link)
    assert v.accept(data, NOW_S) is None
    assert v.rejected == Counter(forged(data))
    assert not v.accepted


@settings(max_examples=400, deadline=None)
@given(
    rng=st.randoms(use_true_random=False),
    link=st.sampled_from(sorted(LINKS)),
    category=st.sampled_from(CATEGORIES),
)
def test_every_fuzz_category_gets_its_rejection_and_legit_traffic_still_passes(
    rng: random.Random, link: str, category: str
) -> None:
    fuzzer = LinkFuzzer(LINKS[link], rng, clock=lambda: NOW_S)
    if category not in fuzzer.categories:
        return  # e.g. no flag byte on the Target-1 link
    v = _validator(link)
    for _ in range(3):  # some history, so a replay has something to replay
        assert v.accept(fuzzer.legit().data, NOW_S) is not None
    case = fuzzer.categories[category]()
    before = sum(v.rejected.values())
    got = v.accept(case.data, NOW_S)
    if case.category == "legit":  # `replay` before anything was sent falls back to a legit case
        assert got is not None
        return
    assert got is None, f"{category}: accepted a bad datagram"
    assert sum(v.rejected.values()) == before + 1
    (reason,) = [r for r, n in v.rejected.items() if n]
    assert reason in case.expected, (category, reason, case.expected, v.last_rejection)
    assert v.rejected[Rejection.INTERNAL_ERROR] == 0
    after = fuzzer.legit()  # a bad datagram never stops the next good one
    assert v.accept(after.data, NOW_S) is not None


@settings(max_examples=200, deadline=None)
@given(rng=st.randoms(use_true_random=False), kind=st.sampled_from(list(Kind)))
def test_random_valid_payloads_are_accepted(rng: random.Random, kind: Kind) -> None:
    link = next(name for name, p in LINKS.items() if kind in p.kinds)
    fuzzer = LinkFuzzer(LINKS[link], rng, clock=lambda: NOW_S)
    v = _validator(link)
    payload = valid_payload(kind, rng, NOW_S, v.config.limits)
    assert v.accept(fuzzer.signed(payload), NOW_S) is not None, v.last_rejection


@pytest.mark.parametrize("link", sorted(LINKS))
async def test_fuzzing_a_running_endpoint_accepts_no_forgery_and_counts_every_rejection(link: str) -> None:
    report = await fuzz_endpoint(link, 3000, seed=11)
    assert report.accepted_forgeries == 0
    assert report.accepted == report.legit > 0
    assert sum(report.rejected.values()) == report.sent - report.legit
    assert report.accounting_errors == []
    assert report.latest_violations == 0 and report.internal_errors == 0 and report.loop_exceptions == 0
    assert report.ok


# --- attacks from another process -----------------------------------------------------------------
def _attacker(port: int, link: str, modes: str, rate_hz: float, duration_s: float, **files: str):
    cmd = [
        sys.executable,
        "-m",
        "sitl.hardening.linkattack",
        "--to",
        f"127.0.0.1:{port}",
        "--link",
        link,
        "--modes",
        modes,
        "--rate",
        str(rate_hz),
        "--duration",
        str(duration_s),
    ]
    for name, path in files.items():
        cmd += [f"--{name.replace('_', '-')}", path]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


async def _until(condition, limit_s: float = 10.0) -> None:
    deadline = time.monotonic() + limit_s  # a liveness bound, not a timing assertion
    while not condition():
        assert time.monotonic() < deadline, "condition not reached"
        await asyncio.sleep(0.002)


async def test_attacks_from_another_process_do_not_stop_the_good_traffic() -> None:
    """Replay, wrong key, spoofed sender (with and without the key) at 10x the good rate."""
    link = LINKS["range"]
    good_rate_hz = 50.0
    endpoint = await open_endpoint(("127.0.0.1", 0), link.config(KEYS), Signer(link.own_id, KEYS))
    port = local_address(endpoint)[1]
    good = Signer(link.sender_id, KEYS)
    rng = random.Random(5)
    workdir = Path(tempfile.mkdtemp(prefix="gatk"))
    key_file, replay_file = workdir / "key", workdir / "recorded.hex"
    key_file.write_text(FUZZ_KEY.hex() + "\n")
    os.chmod(key_file, 0o600)
    sock_good = [
        good.sign(valid_payload(Kind.RANGE, rng, time.time(), endpoint.validator.config.limits))
        for _ in range(20)
    ]
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for data in sock_good:  # the legitimate traffic the attacker records
            sender.sendto(data, ("127.0.0.1", port))
        await _until(lambda: endpoint.validator.accepted[Kind.RANGE] == len(sock_good))
        replay_file.write_text("".join(d.hex() + "\n" for d in sock_good))
        duration_s = 1.5
        attacker = _attacker(
            port,
            "range",
            "replay,wrong_key,spoof,garbage",
            10 * good_rate_hz,
            duration_s,
            replay_file=str(replay_file),
        )
        key_holder = _attacker(port, "range", "spoof", 10 * good_rate_hz, duration_s, key_file=str(key_file))
        good_sent = len(sock_good)
        while attacker.poll() is None or key_holder.poll() is None:
            data = good.sign(valid_payload(Kind.RANGE, rng, time.time(), endpoint.validator.config.limits))
            sender.sendto(data, ("127.0.0.1", port))
            good_sent += 1
            await _until(lambda n=good_sent: endpoint.validator.accepted[Kind.RANGE] == n)
            latest = endpoint.latest(Kind.RANGE)
            assert latest is not None and latest.datagram.header.sequence == decode_header(data).sequence
            await asyncio.sleep(1.0 / good_rate_hz)
        out_a, err_a = attacker.communicate()
        out_k, err_k = key_holder.communicate()
        assert attacker.returncode == 0, err_a
        assert key_holder.returncode == 0, err_k
        sent_a, sent_k = json.loads(out_a)["sent"], json.loads(out_k)["sent"]
        attack_total = sum(sent_a.values()) + sum(sent_k.values())
        v = endpoint.validator
        await _until(lambda: sum(v.rejected.values()) >= attack_total, 5.0)
    finally:
        sender.close()
        endpoint.close()
        for p in workdir.iterdir():
            p.unlink()
        workdir.rmdir()
    assert v.accepted == {Kind.RANGE: good_sent}  # every good datagram, nothing else
    assert sum(v.rejected.values()) == attack_total  # every attack datagram counted, none lost
    assert v.rejected[Rejection.UNEXPECTED_SENDER] == sent_k["spoof"]  # key holder, wrong sender id
    replay_like = sum(v.rejected[r] for r in REPLAY_REASONS)
    assert replay_like == sent_a["replay"]
    assert v.rejected[Rejection.BAD_MAC] >= sent_a["wrong_key"] + sent_a["spoof"]
    assert v.rejected[Rejection.INTERNAL_ERROR] == 0
    assert good_sent > len(sock_good)


async def test_regression_a_delayed_older_datagram_does_not_replace_the_latest_value() -> None:
    """Reordering (or an attacker delaying authentic datagrams within the age bound) cannot roll back."""
    link = LINKS["range"]
    endpoint = await open_endpoint(("127.0.0.1", 0), link.config(KEYS))
    fuzzer = LinkFuzzer(link, random.Random(9))
    older, newer = fuzzer.legit(), fuzzer.legit()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.sendto(newer.data, local_address(endpoint))
        sock.sendto(older.data, local_address(endpoint))  # arrives late, still inside window and age
        await _until(lambda: endpoint.validator.accepted[Kind.RANGE] == 2)
        latest = endpoint.latest(Kind.RANGE)
        assert latest is not None and latest.datagram.header.sequence == newer.sequence
        assert endpoint.reordered == 1 and endpoint.counters()["reordered"] == 1
    finally:
        sock.close()
        endpoint.close()


async def test_fuzz_mode_attacker_with_the_key_gets_nothing_accepted() -> None:
    """Every bad category from another process, the re-signed ones with the real key: all rejected."""
    link = LINKS["peer"]
    endpoint = await open_endpoint(("127.0.0.1", 0), link.config(KEYS), Signer(link.own_id, KEYS))
    workdir = Path(tempfile.mkdtemp(prefix="gfz"))
    key_file = workdir / "key"
    key_file.write_text(FUZZ_KEY.hex() + "\n")
    os.chmod(key_file, 0o600)
    try:
        attacker = _attacker(local_address(endpoint)[1], "peer", "fuzz", 2000.0, 0.5, key_file=str(key_file))
        while attacker.poll() is None:
            await asyncio.sleep(0.01)
        out, err = attacker.communicate()
        assert attacker.returncode == 0, err
        sent = json.loads(out)["total"]
        v = endpoint.validator
        await _until(lambda: sum(v.rejected.values()) == sent)
    finally:
        endpoint.close()
        key_file.unlink()
        workdir.rmdir()
    assert sent > 100 and not v.accepted and v.rejected[Rejection.INTERNAL_ERROR] == 0
    assert v.rejected[Rejection.OUT_OF_RANGE] + v.rejected[Rejection.NON_FINITE] > 0  # re-signed bad values
