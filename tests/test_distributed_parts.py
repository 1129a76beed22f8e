"""The pieces of the distributed filter: Gaussians, messages, faults, the network tree."""

from __future__ import annotations

import json

import numpy as np
import pytest

from drivers.errors import FormatError
from track.distributed import protocol
from track.distributed.faults import Crash, FaultPlan, FaultyTransport, Partition
from track.distributed.gaussian import Canonical
from track.distributed.spanning_tree import build_tree, make_layout
from track.distributed.transport import InMemoryHub


def _random_gaussian(rng, names, dims):
    d = sum(dims)
    A = rng.normal(size=(d, d))
    return rng.normal(size=d), A @ A.T + d * np.eye(d)


def test_canonical_marginal_and_product_match_moment_form():
    rng = np.random.default_rng(0)
    mean, cov = _random_gaussian(rng, "abc", (2, 3, 1))
    g = Canonical.from_moments(["a", "b", "c"], [2, 3, 1], mean, cov)
    m = g.marginal(["c", "a"])
    assert m.names == ("a", "c")
    mm, mc = m.moments()
    idx = np.r_[0:2, 5]
    np.testing.assert_allclose(mm, mean[idx], atol=1e-10)
    np.testing.assert_allclose(mc, cov[np.ix_(idx, idx)], atol=1e-10)
    # product by name, in any block order; a quotient undoes it
    h = Canonical.from_moments(["c", "d"], [1, 2], np.ones(3), np.eye(3))
    p = g + h
    assert p.names == ("a", "b", "c", "d")
    back = (p - h).marginal(["a", "b", "c"])
    np.testing.assert_allclose(back.lam, g.lam, atol=1e-10)
    # swapping a marginal: the result has the new marginal, the same conditional
    new = Canonical.from_moments(["a"], [2], np.array([5.0, -1]), np.eye(2) * 0.1)
    r = g.replace_marginal(g.marginal(["a"]), new)
    rm, rc = r.marginal(["a"]).moments()
    np.testing.assert_allclose(rm, [5, -1], atol=1e-9)
    np.testing.assert_allclose(rc, np.eye(2) * 0.1, atol=1e-9)
    # integrating out a block nobody has information on leaves the rest alone
    z = g + Canonical(("z",), (2,), np.zeros(2), np.zeros((2, 2)))
    np.testing.assert_allclose(z.marginal(["a", "b", "c"]).lam, g.lam, atol=1e-10)


def test_messages_are_plain_json_and_round_trip():
    rng = np.random.default_rng(1)
    mean, cov = _random_gaussian(rng, "Mx", (4, 5))
    g = Canonical.from_moments(["M", "cam01"], [4, 5], mean, cov)
    msg = {"type": "bp", "src": "cam00", "dst": "cam01", "src_inst": 0, "dst_inst": 1,
           "step": 7, "epoch": 3, "version": 2, "ack": 1, "delta": g, "prior": None}
    data = protocol.encode(msg)
    doc = json.loads(data)                       # plain JSON, readable by anything
    assert doc["delta"]["eta"]["dtype"] == "<f8" and doc["delta"]["lam"]["shape"] == [9, 9]
    back = protocol.decode(data)
    assert back["delta"].equal(g) and back["prior"] is None and back["step"] == 7


@pytest.mark.parametrize("bad", [
    b"\x80\x04\x95pickle", b"[]", b'{"type": "evil"}',
    b'{"type": "tick", "step": 1, "epoch": 0, "epochs": 3}',
    b'{"type": "tick", "step": "1", "epoch": 0, "epochs": 3, "stop": false}',
    b'{"type": "done", "node": "a", "step": 0, "epoch": 0, "report": 5}',
])
def test_malformed_messages_raise_format_error(bad):
    with pytest.raises(FormatError):
        protocol.decode(bad)


def test_array_payload_checks_sizes_and_finiteness():
    good = protocol.encode_array(np.ones((2, 2)))
    short = dict(good, shape=[3, 3])
    with pytest.raises(FormatError, match="expected 72 bytes"):
        protocol.decode_array(short, "lam")
    nan = protocol.encode_array(np.array([np.nan]))
    with pytest.raises(FormatError, match="finite"):
        protocol.decode_array(nan, "eta")
    with pytest.raises(FormatError, match="float64"):
        protocol.decode_array(dict(good, dtype="object"), "eta")


def test_layout_gives_every_camera_a_clique_with_its_pose():
    cams = [f"c{i}" for i in range(6)]
    cl = [["c0", "c1", "c2"], ["c2", "c3", "c4"], ["c4", "c5"]]
    lay = make_layout(cams, cl, [(0, 1), (1, 2)])
    for c in cams:
        assert any(c in lay.cliques[k] for k in lay.held_by(c)), c
    assert all(h for h in lay.hosts)
    lay2 = make_layout(cams, cl, [(0, 1), (1, 2)], redundancy=2)
    assert all(len(h) >= 2 for h in lay2.hosts)
    with pytest.raises(ValueError, match="in no clique"):
        make_layout([*cams, "c9"], cl, [(0, 1), (1, 2)])


def test_tree_bridges_dead_cliques_and_ranks_restarted_nodes_last():
    cams = [f"c{i}" for i in range(5)]
    cl = [["c0", "c1"], ["c1", "c2"], ["c2", "c3"], ["c3", "c4"]]
    lay = make_layout(cams, cl, [(0, 1), (1, 2), (2, 3)])
    everyone = dict.fromkeys(cams, 0)
    full = build_tree(lay, everyone, 5)
    assert len(full.edges()) == len(full.neighbours) - 1          # a tree
    # c1 and c2 dead: cliques 1 and 2 are gone, cliques 0 and 3 are bridged
    alive = {c: 0 for c in cams if c not in (lay.hosts[1][0], lay.hosts[2][0])}
    t = build_tree(lay, alive, 5)
    assert set(t.primary) == {0, 3}
    assert t.neighbours[(0, t.primary[0])] == [(3, t.primary[3])]
    assert t.separator(lay, (0, t.primary[0]), (3, t.primary[3])) == ("M",)
    # a node restarted at step 5 is not the root while it is fresh
    root_host = lay.hosts[0][0]
    t = build_tree(lay, {**everyone, root_host: 5}, 5)
    assert t.parent[(0, root_host)] is not None
    assert t.parent[(1, lay.hosts[1][0])] is None


def test_fault_layer_loss_partition_and_delay_are_seeded():
    def run(seed):
        hub = InMemoryHub()
        plan = FaultPlan(loss=0.3, delay_prob=0.5, delay_epochs=2, seed=seed,
                         partitions=[Partition.of([["a"]], 5, 8)])
        a = FaultyTransport(hub.transport("a"), plan)
        b = hub.transport("b")
        a.join(0)
        b.join(0)
        got = []
        for clock in range(12):
            a.set_time(clock, clock)
            for i in range(10):
                a.send("b", f"{clock}:{i}".encode())
            while (env := b.recv(0)) is not None:
                got.append(env.payload.decode())
        a.set_time(20, 20)
        while (env := b.recv(0)) is not None:
            got.append(env.payload.decode())
        return got, a.faults, a.members()

    got, faults, members = run(1)
    assert got == run(1)[0] and got != run(2)[0]
    assert 0.2 < faults.lost / 120 < 0.4 and faults.delayed > 10
    assert not any(g.split(":")[0] in ("5", "6", "7") for g in got)    # partitioned
    assert faults.cut >= 30
    assert set(members) == {"a", "b"}
    plan = FaultPlan(crashes=[Crash("a", 3, 6)])
    assert [plan.alive("a", s) for s in range(2, 8)] == [True, False, False, False, True, True]
    assert plan.incarnation("a", 7) == 6 and plan.incarnation("a", 4) == 0
    with pytest.raises(ValueError):
        FaultPlan(loss=1.5)
