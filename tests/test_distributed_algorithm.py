"""Distributed BK filter on the in-memory transport: exactness, loss, dead nodes, partitions.

The linear model of tests/distributed_helpers.py has an exact centralised BK answer
(reference_bk on the dense joint), so "converged" is checked to rounding error, and every fault
is injected through the fault layer with fixed seeds.
"""

from __future__ import annotations

import numpy as np
import pytest
from distributed_helpers import LinearModel, chain_layout, reference_bk, ring_world

from track.distributed.faults import Crash, FaultPlan, Partition
from track.distributed.simulate import simulate
from track.distributed.spanning_tree import make_layout

STEPS = range(48)


@pytest.fixture(scope="module")
def world():
    names, cams, obs = ring_world(6, 48, seed=3)
    model = LinearModel("c0", cams[0])
    layout = chain_layout(names, 2)
    return names, cams, obs, model, layout


@pytest.fixture(scope="module")
def reference_errors(world):
    """Centralised BK's own camera errors against the truth (the toy drifts ~0.1 m)."""
    names, cams, obs, model, layout = world
    ref = reference_bk(layout, model, obs, STEPS)
    out = {}
    for i, n in enumerate(names):
        k = next(k for k, cl in enumerate(layout.cliques) if n in cl)
        m, _ = ref[k].block_moments([n])
        out[n] = float(np.hypot(*(m - cams[i])))
    return out


def _no_worse(errs: dict[str, float], ref: dict[str, float], slack_m: float) -> None:
    for n, e in errs.items():
        assert e <= ref[n] + slack_m, (n, e, ref[n])


def _max_diff_to_reference(res, ref) -> float:
    worst = 0.0
    for nd in res.nodes.values():
        for k, c in nd.cliques.items():
            for v in c.belief.names:
                a, _ = c.belief.block_moments([v])
                b, _ = ref[k].block_moments([v])
                worst = max(worst, float(np.abs(a - b).max()))
    return worst


def _camera_errors(res, cams, names, skip=()) -> dict[str, float]:
    out = {}
    for i, n in enumerate(names):
        if n in skip or n not in res.nodes:
            continue
        p = res.nodes[n].report()["cameras"].get(n)
        if p is not None:
            out[n] = float(np.hypot(p["x"] - cams[i, 0], p["y"] - cams[i, 1]))
    return out


def test_no_loss_equals_centralised_bk(world):
    _names, _cams, obs, model, layout = world
    ref = reference_bk(layout, model, obs, STEPS)
    res = simulate(layout, model, obs, STEPS, epochs=len(layout.cliques) + 1)
    assert _max_diff_to_reference(res, ref) < 1e-9
    assert max(res.disagreement) < 1e-9


def test_30_percent_loss_converges_to_centralised_bk_with_enough_epochs(world):
    _names, _cams, obs, model, layout = world
    ref = reference_bk(layout, model, obs, STEPS)
    res = simulate(layout, model, obs, STEPS, epochs=20, plan=FaultPlan(loss=0.3, seed=1))
    assert res.lost > 100                      # the loss really happened
    assert _max_diff_to_reference(res, ref) < 1e-8


def test_delayed_messages_still_converge(world):
    _names, _cams, obs, model, layout = world
    ref = reference_bk(layout, model, obs, STEPS)
    plan = FaultPlan(loss=0.1, delay_prob=0.5, delay_epochs=2, seed=2)
    res = simulate(layout, model, obs, STEPS, epochs=30, plan=plan)
    assert _max_diff_to_reference(res, ref) < 1e-8


def test_too_few_epochs_gives_valid_but_less_informed_beliefs(world):
    _names, _cams, obs, model, layout = world
    ref = reference_bk(layout, model, obs, STEPS)
    diffs = []
    for epochs in (1, 3, 20):
        res = simulate(layout, model, obs, STEPS, epochs=epochs, plan=FaultPlan(loss=0.5, seed=4))
        for nd in res.nodes.values():
            for c in nd.cliques.values():
                # a proper Gaussian at every node: positive definite information
                assert np.linalg.eigvalsh(c.belief.lam).min() > 0
        diffs.append(_max_diff_to_reference(res, ref))
    assert diffs[0] > diffs[1] > diffs[2]
    assert diffs[0] > 1e-3 and diffs[2] < 1e-6


def test_dead_node_others_keep_estimating(world, reference_errors):
    names, cams, obs, model, layout = world
    plan = FaultPlan(loss=0.2, crashes=[Crash("c3", at_step=16)], seed=5)
    res = simulate(layout, model, obs, STEPS, epochs=20, plan=plan)
    assert "c3" not in res.nodes and len(res.nodes) == 5
    # the clique held by c3 is gone; the survivors are bridged into one tree and agree
    assert res.disagreement[-1] < 1e-8
    errs = _camera_errors(res, cams, names)
    assert set(errs) == {"c0", "c1", "c2", "c4", "c5"}
    _no_worse(errs, reference_errors, 0.05)     # fewer observations, similar quality
    # estimation went on after the crash: the object track of a survivor keeps moving
    xy = [r["c4"]["object_xy"] for r in res.reports[16:]]
    assert np.ptp(np.asarray(xy), axis=0).max() > 1.0


def test_restarted_node_is_aligned_to_the_survivors(world, reference_errors):
    names, cams, obs, model, layout = world
    plan = FaultPlan(loss=0.2, crashes=[Crash("c2", at_step=12, restart_step=24)], seed=6)
    res = simulate(layout, model, obs, STEPS, epochs=20, plan=plan)
    assert res.nodes["c2"].incarnation == 24
    assert res.disagreement[-1] < 1e-8
    # the fresh node got its clique's information back from its neighbours
    _no_worse(_camera_errors(res, cams, names), reference_errors, 0.05)


def test_partition_heals_and_beliefs_agree_again(world, reference_errors):
    names, cams, obs, model, layout = world
    part = Partition.of([["c0", "c1", "c2"], ["c3", "c4", "c5"]], start_step=14, heal_step=30)
    seen: dict[int, set[str]] = {}

    def watch(step, nodes):
        seen[step] = set(nodes["c0"].tree.primary.values())

    res = simulate(layout, model, obs, STEPS, epochs=20, plan=FaultPlan(partitions=[part]),
                   on_step=watch)
    # during the partition c0 sees (and builds its tree from) its own side only
    assert seen[20] == {"c0", "c1", "c2"} and seen[40] == {"c0", "c1", "c2", "c3", "c4"}
    d = np.asarray(res.disagreement)
    assert d[:14].max() < 1e-8
    assert d[14:30].max() > 0.1           # the two sides drifted apart (each tracks alone)
    # bounded recovery: one joint distribution again from the first step after the heal
    assert d[30:].max() < 1e-8
    _no_worse(_camera_errors(res, cams, names), reference_errors, 0.05)


def test_replica_takes_over_a_dead_primary(world, reference_errors):
    names, cams, obs, model, _ = world
    layout = chain_layout(names, 3, redundancy=2)
    assert all(len(h) >= 2 for h in layout.hosts)
    victim = layout.hosts[1][0]
    plan = FaultPlan(loss=0.1, crashes=[Crash(victim, at_step=10)], seed=7)
    res = simulate(layout, model, obs, STEPS, epochs=20, plan=plan)
    nd = res.nodes[layout.hosts[1][1]]
    assert nd.tree.primary[1] == nd.name          # the replica now holds the primary copy
    assert res.disagreement[-1] < 1e-8
    # the dead camera's pose is still known (from the replica's copy)
    pose = nd.report(all_cameras=True)["cameras"][victim]
    i = names.index(victim)
    err = float(np.hypot(pose["x"] - cams[i, 0], pose["y"] - cams[i, 1]))
    assert err < reference_errors[victim] + 0.05


def test_quiet_after_convergence_and_traffic_counted(world):
    names, _cams, obs, model, layout = world
    short = simulate(layout, model, obs, STEPS, epochs=10)
    long = simulate(layout, model, obs, STEPS, epochs=40)
    # acknowledged edges go quiet: 4x the epochs cost far less than 4x the messages
    assert long.messages.sum() < 1.3 * short.messages.sum()
    assert short.bytes.sum() > 0 and short.messages.shape == (len(STEPS), len(names))


def test_malformed_messages_are_dropped_not_fatal(world):
    _names, _cams, obs, model, layout = world
    res = simulate(layout, model, obs, range(3), epochs=3)
    nd = res.nodes["c1"]
    for junk in (b"\x80\x04pickle", b"{}", b'{"type": "bp"}', b"[1, 2]"):
        nd.receive(junk)
    assert nd.dropped_bad == 4
    assert nd.tick(3, 0, 3) is None


def test_node_holding_two_adjacent_cliques_passes_locally(world):
    names, _cams, obs, model, layout = world
    two = make_layout(names, [list(c) for c in layout.cliques], list(layout.edges),
                      owners=["c0", "c0", "c2", "c3", "c4"])
    assert two.held_by("c0") == [0, 1]
    ref = reference_bk(two, model, obs, STEPS)
    res = simulate(two, model, obs, STEPS, epochs=10, plan=FaultPlan(loss=0.2, seed=8))
    assert _max_diff_to_reference(res, ref) < 1e-8
