"""One delivered frame decoded by several receivers (the plant's four inverters): the shared
CRC and unpack give each receiver what a lone receiver gets (oracle: a fresh Receiver per
frame, and the CRC from `compute_crc`), its own values dict and its own E2E state; a
mutable payload changed in place is never answered from the memo."""

from __future__ import annotations

import random

from dbc.codec import Encoder, Receiver
from dbc.e2e import E2EStatus, compute_crc
from dbc.network import load

WHEELS = ("FL", "FR", "RL", "RR")


def _cmd(enc: Encoder, rng: random.Random, now_ns: int):  # type: ignore[no-untyped-def]
    values: dict[str, float | int] = {"ECU_Mode": 2}
    for w in WHEELS:
        values[f"TrqReq_{w}"] = round(rng.uniform(-100.0, 100.0), 1)
        values[f"Enable_{w}"] = rng.randrange(2)
    msg = enc.encode("ECU_TorqueCmd", values, now_ns=now_ns)
    msg.data = bytes(msg.data)  # as a lockstep delivery hands it out (immutable, shared)
    return msg


def test_shared_frame_decodes_like_a_lone_receiver() -> None:
    net = load()
    enc = Encoder(net, node="ECU")
    rng = random.Random(3)
    inverters = [Receiver(net, node=f"INV_{w}") for w in WHEELS]
    lone = Receiver(net, node="INV_FL")
    cfg = net.message("ECU_TorqueCmd").e2e
    assert cfg is not None
    for k in range(60):
        msg = _cmd(enc, rng, k * 1_000_000)
        if k == 30:
            data = bytearray(msg.data)
            data[3] ^= 0x40  # corrupted on the wire: every receiver must see CRC_ERROR
            msg.data = bytes(data)
        expected = lone.decode(msg, k * 1_000_000)
        got = [rx.decode(msg, k * 1_000_000) for rx in inverters]
        for d in got:
            assert d.values == expected.values
            assert d.e2e is expected.e2e
        assert len({id(d.values) for d in got}) == len(got)
        assert (msg.data[0] == compute_crc(cfg, msg.data)) == (k != 30)
    assert expected.e2e is E2EStatus.OK
    for rx in inverters:
        st = rx.state("ECU_TorqueCmd")
        assert st.counts == lone.state("ECU_TorqueCmd").counts
        assert st.counts[E2EStatus.CRC_ERROR] == 1


def test_values_of_one_receiver_do_not_leak_to_another() -> None:
    net = load()
    msg = _cmd(Encoder(net, node="ECU"), random.Random(1), 0)
    a = Receiver(net, node="INV_FL").decode(msg, 0)
    a.values["TrqReq_FL"] = 1e9
    b = Receiver(net, node="INV_FR").decode(msg, 0)
    assert b.values["TrqReq_FL"] != 1e9


def test_mutable_payload_changed_in_place_is_decoded_again() -> None:
    net = load()
    enc = Encoder(net, node="ECU")
    rng = random.Random(5)
    first = _cmd(enc, rng, 0)
    second = _cmd(enc, rng, 1_000_000)
    buf = bytearray(first.data)
    first.data = buf
    rx = Receiver(net, node="INV_FL")
    d1 = rx.decode(first, 0)
    buf[:] = second.data  # same object, new content (e.g. a reused receive buffer)
    d2 = rx.decode(first, 1_000_000)
    assert d2.values == Receiver(net, node="INV_RR").decode(second, 0).values
    assert d2.values != d1.values
    assert d2.e2e is E2EStatus.OK
