"""The short form of bench/fuzz_links.py (issue 16): 2 x 10^4 random and mutated datagrams at a
flying coordinator link (from foreign ports and from the peer's address, plain and signed) and at
vehiclesim (foreign with signing on, then from the GCS's address): 0 crashes, 0 hangs, every
datagram counted, no state change from a foreign source."""

from __future__ import annotations

import pytest

from bench import fuzz_links

pytestmark = [pytest.mark.integration, pytest.mark.xdist_group("flights")]


@pytest.mark.timeout(240)
def test_fuzz_short_form() -> None:
    r = fuzz_links.run(datagrams=20_000, seed=16, time_limit_s=180.0)
    assert not r["timed_out"]
    assert r["coordinator_crashes"] == 0 and r["vehiclesim_crashes"] == 0, r
    f = r["coordinator_foreign"]
    assert f["sent"] == 10_000 and f["hangs"] == 0
    assert f["foreign_counted"] == f["sent"]  # every foreign datagram counted, and dropped:
    assert f["reads"] == f["sent"] + f["vehicle_datagrams"]  # the codec saw the vehicle's only
    assert f["bytes_to_foreign_ports"] == 0 and not f["peer_moved"] and f["spoofed_states"] == 0
    assert f["mode_at_start"] == "OFFBOARD" and f["altitude_at_start_m"] > 1.0  # flying
    for name in ("coordinator_peer", "coordinator_peer_signed"):
        p = r[name]
        assert p["hangs"] == 0 and p["foreign"] == 0
        assert p["reads"] == p["codec_datagrams"] == p["sent"] >= 5_000
        assert p["bad_data"] > 0 and p["truncated"] > 0 and p["foreign_ids"] > 0
    s = r["coordinator_peer_signed"]
    assert s["frames_in"] == s["signing_accepted"]  # nothing unsigned or badly signed got in
    assert s["signing_unsigned"] > 0 and s["signing_bad_signature"] > 0
    v = r["vehiclesim_foreign_signed"]
    assert v["read"] == v["sent"] == 10_000
    assert not (v["remote_moved"] or v["mode_changed"] or v["armed_changed"])
    assert v["unsigned_rejected"] > 0 and v["bad_signature"] > 0
    vp = r["vehiclesim_peer"]
    assert vp["read"] == vp["sent"] == 10_000 and vp["state_finite"]
