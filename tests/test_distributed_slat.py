"""Distributed SLAT with the real observation model against the centralised BK filter."""

from __future__ import annotations

import numpy as np
import pytest
from distributed_helpers import small_tower

from drivers.errors import UsageError
from drivers.files import read_json
from rig.distributed import run_distributed, slat_layout
from track.slat import junction_tree_for, run_bk


@pytest.fixture(scope="module")
def small():
    sc, _ = small_tower(40)
    return sc


def test_same_cliques_as_the_centralised_filter(small):
    layout = slat_layout(small, 2)
    jt = junction_tree_for(small, 2)
    names = small.camera_names
    assert layout.cliques == tuple(tuple(names[c] for c in cl) for cl in jt.cliques)
    # every camera that observed is a node, each holding a clique with its own pose (the
    # gauge, which has no pose block, holds a copy of clique 0)
    assert set(layout.nodes) == set(names)
    for n in layout.nodes:
        ks = layout.held_by(n)
        assert ks and (any(n in layout.cliques[k] for k in ks) or ks == [0])


@pytest.mark.parametrize("loss", [0.0, 0.3])
def test_matches_centralised_bk_within_a_centimetre(small, loss, tmp_path):
    # the distributed nodes keep each camera's first ROP anchor (their evidence factors live on
    # fixed variables), never re-linearise and use the paper's chain cliques, so they are
    # compared with the centralised BK that does the same
    central = run_bk(small, clique_size=2, reanchor=False, lags=0, relinearise=False,
                     cliques="chain")
    out = tmp_path / "poses.json"
    doc = run_distributed(small, loss=loss, epochs=12, clique_size=2, mode="inprocess",
                          out=out, progress=False)
    assert set(doc["cameras"]) == set(central.poses)
    for n, (m, _) in central.poses.items():
        c = doc["cameras"][n]
        assert np.hypot(c["x"] - m[0], c["y"] - m[1]) < 0.01, n
        assert abs(np.angle(np.exp(1j * (c["yaw"] - m[2])))) < 0.01, n
    written = read_json(out)
    assert set(written) == {"cameras", "trajectory", "distributed"}
    assert np.asarray(written["cameras"]["cam00"]["cov"]).shape == (3, 3)
    assert len(written["trajectory"]) == small.steps
    traj_err = np.linalg.norm(np.asarray(written["trajectory"]) - central.trajectory, axis=1)
    assert traj_err[central.run.first_step:].max() < 0.05
    if loss:
        assert written["distributed"]["lost"] > 0


def test_bad_arguments_are_usage_errors(small):
    with pytest.raises(UsageError, match="--loss"):
        run_distributed(small, loss=1.5, mode="inprocess")
    with pytest.raises(UsageError, match="--epochs"):
        run_distributed(small, epochs=0, mode="inprocess")
    with pytest.raises(UsageError, match="mode"):
        run_distributed(small, mode="threads")
