"""Cooperative positioning: peer columns built from another robot's track, MILUV's robot-to-robot
rows, and the two passes on the three MILUV robots (real data)."""

import tempfile
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import cooperative as co
from jaxnav.errors import InputError
from jaxnav.flight import Flight
from jaxnav.rotation import quat_from_euler

MILUV = ("miluv_cirObstacles_3_random_0", "data", "source_data", "miluv", "cirObstacles_3_random_0")


def _track(T=101, cov=0.04, yaw=0.0):
    t = np.linspace(0.0, 10.0, T)
    pos = np.stack([t, np.zeros(T), np.ones(T)], -1)  # 1 m/s along x at 1 m height
    q = np.broadcast_to(np.asarray(quat_from_euler(0.0, 0.0, yaw)), (T, 4))
    return co.Track(t, pos, q, np.broadcast_to(cov * np.eye(3), (T, 3, 3)), {"b": np.array([1.0, 0.0, 0.0])})


def test_tag_track_rotates_the_lever_and_interpolates():
    tr = _track(yaw=np.pi / 2)
    p, cov = co.tag_track(tr, "b", np.array([0.05, 5.0]))
    # yaw 90°: the body x lever points along navigation y
    np.testing.assert_allclose(p, [[0.05, 1.0, 1.0], [5.0, 1.0, 1.0]], atol=1e-12)
    np.testing.assert_allclose(cov, np.broadcast_to(0.04 * np.eye(3), (2, 3, 3)))


def test_with_peers_appends_columns_with_track_noise_and_lever():
    T, M = 201, 2
    t = np.linspace(0.0, 10.0, T)
    fl = Flight(
        t=jnp.asarray(t),
        accel=jnp.zeros((T, 3)),
        gyro=jnp.zeros((T, 3)),
        ranges=jnp.zeros((T, M)),
        range_mask=jnp.zeros((T, M), bool),
        anchors=jnp.asarray([[0.0, 5.0, 0.0], [5.0, 5.0, 0.0]]),
        lever_arm=jnp.asarray([0.0, 0.0, 0.1]),
    )
    peers = co.PeerRanges(
        t=np.array([1.02, 2.0, 7.49]),
        tag=np.array(["a", "a", "c"]),
        peer=np.array(["B", "B", "B"]),
        peer_tag=np.array(["b", "b", "b"]),
        range_m=np.array([3.0, 3.5, 4.0]),
    )
    own = np.stack([t, -3.0 * np.ones(T), np.ones(T)], -1)  # 3 m beside the peer's path, along −y
    tags = {"a": np.array([0.0, 0.1, 0.0]), "c": np.array([0.0, -0.1, 0.0])}
    out, cols = co.with_peers(fl, peers, {"B": _track()}, tags, own, sigma_r=0.1, inflate=2.0)
    assert cols == [("a", "B", "b"), ("c", "B", "b")]
    assert out.ranges.shape == (T, M + 2) and out.anchor_track.shape == (T, M + 2, 3)
    i = np.searchsorted(t, [1.0, 2.0, 7.5])
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(out.range_mask[:, 2])), i[:2])
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(out.range_mask[:, 3])), i[2:])
    np.testing.assert_allclose(np.asarray(out.ranges)[i, [2, 2, 3]], [3.0, 3.5, 4.0])
    # the peer tag: the track plus its (unrotated) lever; fixed anchors repeated
    np.testing.assert_allclose(
        np.asarray(out.anchor_track)[:, 2], np.stack([t + 1.0, 0 * t, 1 + 0 * t], -1), atol=1e-12
    )
    np.testing.assert_allclose(np.asarray(out.anchor_track)[:, :M], np.broadcast_to(np.asarray(fl.anchors), (T, M, 3)))
    # isotropic peer covariance c I: R = σ_r² + κ c along any line of sight; anchor columns keep σ_r
    np.testing.assert_allclose(np.asarray(out.range_sd)[:, 2:], np.sqrt(0.01 + 2.0 * 0.04), rtol=1e-12)
    assert np.all(np.asarray(out.range_sd)[:, :M] == 0)
    np.testing.assert_allclose(np.asarray(out.lever_arm), [[0, 0, 0.1], [0, 0, 0.1], [0, 0.1, 0], [0, -0.1, 0]])
    with pytest.raises(InputError, match="own_tags"):
        co.with_peers(fl, peers, {"B": _track()}, {"a": tags["a"]}, own, 0.1)
    with pytest.raises(InputError, match="no robot-to-robot range"):
        co.with_peers(fl, peers, {"C": _track()}, tags, own, 0.1)
    with pytest.raises(InputError, match="non-finite range_m"):
        co.with_peers(fl, peers._replace(range_m=np.array([3.0, np.nan, 4.0])), {"B": _track()}, tags, own, 0.1)
    with pytest.raises(InputError, match="tags"):
        co.run_team({"A": fl}, {"A": peers}, {}, inflate=1.0)


def _sim():
    import jax

    from jaxnav.models import MODELS
    from jaxnav.models.base import InitStd, default_params
    from jaxnav.sim import SimConfig, default_sim_params, simulate

    init = InitStd(
        pos=jnp.full(3, 0.3),
        vel=jnp.full(3, 0.1),
        att=jnp.full(3, 0.03),
        acc_bias=jnp.full(3, 0.05),
        gyr_bias=jnp.full(3, 0.005),
    )
    sp = default_sim_params(bias0_acc=init.acc_bias, bias0_gyr=init.gyr_bias)
    params = default_params(sigma_r=0.1, init=init)
    fl, tr = simulate(jax.random.PRNGKey(5), SimConfig(duration=60.0), sp)
    model = MODELS["eskf"]
    x0, P0 = model.init(params, tr.pos[0], tr.vel[0], tr.quat[0])
    return model, params, fl, tr, x0, P0


def test_peers_parked_on_anchors_reproduce_the_anchor_run_and_a_moving_peer_restores_observability():
    """Two anchors' ranges re-entered as robot-to-robot ranges to peers that stand on those anchors
    (exact tracks, zero covariance) give the four-anchor run (same updates, same order); with two
    anchors only the flight drifts by metres, and one exactly known peer flying its own circle
    brings it back to decimetres (simulated flight, eskf)."""
    from jaxnav import filter as kf

    model, params, fl, tr, x0, P0 = _sim()
    t = np.asarray(fl.t)
    T = t.size
    err = lambda e: float(np.mean(np.linalg.norm(np.asarray(e.position) - np.asarray(tr.pos), axis=1)))  # noqa: E731
    full = kf.run(model, params, fl, x0, P0)
    two = fl._replace(range_mask=fl.range_mask & (jnp.arange(4) < 2)[None])
    solo = kf.run(model, params, two, x0, P0)
    m = np.asarray(fl.range_mask)
    rows = [(k, j) for k in range(T) for j in (2, 3) if m[k, j]]
    peers = co.PeerRanges(
        t[[k for k, _ in rows]],
        np.full(len(rows), "a"),
        np.asarray([f"P{j}" for _, j in rows]),
        np.full(len(rows), "b"),
        np.asarray([float(fl.ranges[k, j]) for k, j in rows]),
    )

    def still(p):
        return co.Track(
            t,
            np.broadcast_to(p, (T, 3)),
            np.tile([1.0, 0, 0, 0], (T, 1)),
            np.zeros((T, 3, 3)),
            {"b": np.zeros(3)},
        )

    tracks = {f"P{j}": still(np.asarray(fl.anchors[j])) for j in (2, 3)}
    parked, cols = co.with_peers(two, peers, tracks, {"a": np.zeros(3)}, np.asarray(solo.position), 0.1)
    assert cols == [("a", "P2", "b"), ("a", "P3", "b")]
    est = kf.run(model, params, parked, x0, P0)
    np.testing.assert_allclose(np.asarray(est.x), np.asarray(full.x), rtol=0, atol=1e-9)
    # one peer on its own circle, known exactly, ranged at 10 Hz with the anchors' noise
    w = 0.25
    pB = np.stack([1.5 + 2 * np.cos(w * t), -1.0 + 2 * np.sin(w * t), 1.0 + 0.3 * np.sin(0.5 * w * t)], -1)
    k = np.arange(3, T, 10)
    rr = np.linalg.norm(np.asarray(tr.pos)[k] - pB[k], axis=1) + 0.1 * np.random.default_rng(0).normal(size=k.size)
    one = co.PeerRanges(t[k], np.full(k.size, "a"), np.full(k.size, "B"), np.full(k.size, "b"), rr)
    moving = co.Track(t, pB, np.tile([1.0, 0, 0, 0], (T, 1)), np.zeros((T, 3, 3)), {"b": np.zeros(3)})
    fl3, _ = co.with_peers(two, one, {"B": moving}, {"a": np.zeros(3)}, np.asarray(solo.position), 0.1)
    e_full, e_solo, e_peer = err(full), err(solo), err(kf.run(model, params, fl3, x0, P0))
    assert e_solo > 1.0 and e_peer < 0.2 * e_solo and e_peer < 0.5, (e_full, e_solo, e_peer)


@pytest.fixture(scope="module")
def miluv(shared_data):
    from jaxnav.io.convert_miluv import convert_miluv, miluv_peer_ranges

    exp = shared_data.joinpath(*MILUV)
    with tempfile.TemporaryDirectory() as tmp:
        dss = {r: convert_miluv(exp, Path(tmp) / r, robot=r) for r in ("ifo001", "ifo002", "ifo003")}
    return exp, dss, {r: miluv_peer_ranges(exp, r) for r in dss}


def test_miluv_peer_rows_are_the_rows_the_converter_leaves_out(miluv):
    import pandas as pd

    exp, dss, peers = miluv
    tags = {r: set(ds.meta["tags"]) for r, ds in dss.items()}
    for r, ds in dss.items():
        n_rows = len(pd.read_csv(exp / r / "uwb_range.csv"))
        pr = peers[r]
        assert pr.t.size == n_rows - ds.range_t.size > 50  # every row is an anchor or a peer row
        assert set(pr.tag) <= tags[r] and set(pr.peer) == set(dss) - {r}
        assert all(b in tags[q] for q, b in zip(pr.peer, pr.peer_tag))
        assert np.all(np.isfinite(pr.range_m)) and np.all((pr.range_m > 0) & (pr.range_m < 20))
        assert ds.imu_t[0] <= pr.t.min() and pr.t.max() <= ds.imu_t[-1]  # the shared time base


def test_miluv_peer_ranges_error_names_the_robot(tmp_path):
    from jaxnav.io.convert_miluv import miluv_peer_ranges

    with pytest.raises(InputError, match="ifo009"):
        miluv_peer_ranges(tmp_path, "ifo009")


def test_miluv_peer_ranges_leave_out_a_bad_row_and_say_where(miluv, tmp_path):
    """A robot-to-robot row with an empty range is left out with a warning naming the file and
    its CSV line; the others are kept."""
    import shutil

    from jaxnav.io.convert_miluv import miluv_peer_ranges

    exp, _, peers = miluv
    cfg = next(p for p in exp.parents if (p / "config").is_dir()) / "config"
    dst = tmp_path / exp.name
    shutil.copytree(exp / "ifo001", dst / "ifo001")
    lines = (dst / "ifo001" / "uwb_range.csv").read_text().splitlines()
    k = next(i for i, ln in enumerate(lines[1:], 1) if ",10,20," in ln or ",20,10," in ln)
    lines[k] = "," + lines[k].split(",", 1)[1]  # empty range cell
    (dst / "ifo001" / "uwb_range.csv").write_text("\n".join(lines) + "\n")
    with pytest.warns(UserWarning, match=rf"uwb_range.csv.*1 robot-to-robot row.*line\(s\) {k + 1}"):
        pr = miluv_peer_ranges(dst, "ifo001", config_dir=cfg)
    assert pr.t.size == peers["ifo001"].t.size - 1 and np.all(np.isfinite(pr.range_m))


@pytest.mark.usefixtures("fresh_memory")
@pytest.mark.slow
def test_peer_pass_lowers_every_miluv_robots_filter_error(miluv, capsys, tmp_path):
    """The robot-to-robot ranges add information: with them (κ = 2; the NLL picks 1 or 2 on these
    flights, docs/real_data.md), each robot's filter error against mocap is lower than alone.
    Run through ``jaxnav team --json --out``, which calls :func:`jaxnav.cooperative.run_team`;
    the TUM files it writes give the errors it reports."""
    import json

    from jaxnav.cli import main
    from jaxnav.io.dataset import to_flight
    from jaxnav.io.tum import read_tum
    from jaxnav.metrics import position_errors

    exp, dss, peers = miluv
    argv = ["team", str(exp), "--kappa", "2", "--nlos", "0.2,1.25,0.433", "--json", "--out", str(tmp_path)]
    assert main(argv) == 0
    obj = json.loads(capsys.readouterr().out)
    assert obj["kappa"] == 2.0 and obj["kind"] == "px4"
    assert json.loads((tmp_path / "results.json").read_text())["robots"] == obj["robots"]
    for r, row in obj["robots"].items():
        assert row["peer_ranges"] == peers[r].t.size and row["anchor_ranges"] == dss[r].range_t.size
        solo, peer = row["solo"]["eskf_m"], row["peers"]["eskf_m"]
        assert peer < 0.9 * solo, (r, solo, peer)
        assert row["healthy"] and np.isfinite(obj["nll_per_range"]["2.0"][r])
        f = to_flight(dss[r], placement="nearest")
        t, p, q = read_tum(obj["trajectories"][r]["eskf_peers"])
        np.testing.assert_array_equal(t, np.round(np.asarray(dss[r].imu_t), 6))
        e = position_errors(p, np.asarray(f.truth_pos), np.asarray(f.truth_valid))["mean_error_m"]
        assert abs(e - peer) < 1e-5
        assert set(obj["trajectories"][r]) == {
            "eskf_solo",
            "eskf_smoothed_solo",
            "eskf_peers",
            "eskf_smoothed_peers",
            "eskf",
            "eskf_smoothed",
            "truth",
        }
        # the pass kept is the one that explains the robot's own anchor ranges better (no truth),
        # and its trajectory is the one written as eskf.tum
        nll = row["anchor_nll_per_range"]
        assert row["chosen"] == min(nll, key=nll.get), nll
        kept = p if row["chosen"] == "peers" else read_tum(obj["trajectories"][r]["eskf_solo"])[1]
        assert read_tum(obj["trajectories"][r]["eskf"])[1].tolist() == kept.tolist()


@pytest.mark.usefixtures("fresh_memory")
@pytest.mark.slow
def test_the_anchor_likelihood_keeps_the_peer_pass_only_where_it_helps(miluv):
    """With the gate alone (no mixture) ifo003's solo track is 6 m off and the peer pass helps
    ifo003 but hurts the other two (docs/real_data.md).  The pass kept per robot — the one with
    the lower innovation NLL of the robot's own anchor ranges, no truth — is the one with the
    lower error against mocap on every robot."""
    from jaxnav.config import preset
    from jaxnav.io.dataset import to_flight
    from jaxnav.metrics import position_errors

    _, dss, peers = miluv
    flights = {r: to_flight(ds, placement="nearest") for r, ds in dss.items()}  # as jaxnav team
    res = co.run_team(
        flights,
        peers,
        {r: ds.meta["tags"] for r, ds in dss.items()},
        preset("px4")._replace(nlos_prob=0.0),
        inflate=4.0,
    )
    for r, f in flights.items():

        def ev(rr, f=f):
            return position_errors(np.asarray(rr.est.position), np.asarray(f.truth_pos), np.asarray(f.truth_valid))[
                "mean_error_m"
            ]

        errors = {"solo": ev(res.solo[r]), "peers": ev(res.peer[r])}
        assert res.chosen[r] == min(errors, key=errors.get), (r, errors, res.chosen)
        assert ev(res.best(r)) == min(errors.values())
    assert set(res.chosen.values()) == {"solo", "peers"}  # both outcomes occur here


def test_team_command_rejects_bad_arguments(miluv, capsys):
    from jaxnav.cli import main

    exp = str(miluv[0])
    for argv, field in (
        (["--robots", "ifo001"], "--robots"),
        (["--kappa", "1,x"], "--kappa"),
        (["--kappa", "0"], "--kappa"),
    ):
        assert main(["team", exp, *argv]) == 2
        assert field in capsys.readouterr().err
