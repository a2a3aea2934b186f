"""Fuzzing the robot-side decoder: >= 10^6 random and mutated packets through control.firmware."""

from __future__ import annotations

import pytest

from control import firmware
from core import packet
from radio.fuzz import KINDS, run_fuzz


def _check(report) -> None:
    assert report.exceptions == 0, report.first_exception
    assert report.mismatches == 0, report.first_mismatch
    assert report.bad_accepted_keyed == 0
    assert report.counters_match
    assert set(report.by_kind) == set(KINDS)
    assert report.ok


@pytest.mark.slow
def test_a_million_fuzzed_packets():
    report = run_fuzz(1_000_000, seed=20240601)
    _check(report)
    keyed = report.counts["keyed"]
    for reason in ("length", "magic", "version", "crc", "reserved", "tag", "unbound", "address",
                   "stale", "replay", "accepted"):
        assert keyed.get(reason, 0) > 100, reason   # every path exercised, not just one
    assert report.counts["keyless"].get("range", 0) > 0


def test_fuzz_quick_run_other_seed():
    _check(run_fuzz(20_000, seed=7))


def test_fuzz_detects_a_decoder_that_skips_the_tag(monkeypatch):
    """The oracle is not the decoder: a decoder that ignores the key is caught at once."""
    real = packet.decode_wheels

    def no_tag_check(data, key=None, nonce=0):
        if len(data) == packet.WHEEL_TAGGED_SIZE:
            stripped = bytes([data[0], packet.VERSION, data[2], data[3] & ~packet.FLAG_AUTH_TAG,
                              *data[4:20]])
            crc = packet.crc16_ccitt_false(stripped)
            return real(stripped + crc.to_bytes(2, "little"))
        return real(data, None)

    monkeypatch.setattr(firmware.packet, "decode_wheels", no_tag_check)
    report = run_fuzz(5_000, seed=3)
    assert report.bad_accepted_keyed > 0
    assert report.mismatches > 0 and not report.ok


def test_fuzz_detects_a_firmware_that_keeps_its_nonce_across_a_reboot(monkeypatch):
    """Without a new boot nonce, packets recorded before the reboot verify again: the oracle
    (which expects a fresh nonce) sees them accepted."""
    real = firmware.Firmware.reboot

    def reboot_keeping_nonce(self, k):
        nonce = self.boot_nonce[k]
        real(self, k)
        self.boot_nonce[k] = nonce

    monkeypatch.setattr(firmware.Firmware, "reboot", reboot_keeping_nonce)
    monkeypatch.setattr("radio.fuzz.REBOOT_PROB", 5e-3)
    report = run_fuzz(5_000, seed=5)
    assert report.by_kind.get("old_boot", 0) > 0
    assert report.bad_accepted_keyed > 0 and not report.ok
