"""Cooperative positioning from robot-to-robot UWB ranges, in two passes (beyond the paper).

Multi-robot UWB systems (MILUV: three quadrotors, two tags each) range between the robots' tags
as well as to the anchors; on MILUV those are 83 of the 148 range rows of each robot.  A range
from one of robot i's tags to a tag of robot j is a range to an anchor that moves, whose position
is only estimated.  This module uses them without a joint filter:

1. **Solo pass**: each robot's filter and RTS smoother on its anchor ranges alone
   (:func:`solo`), giving every robot's smoothed tag trajectories and position covariances
   (:class:`Track`).
2. **Peer pass**: each robot again, with one extra range column per (own tag, peer robot, peer
   tag) (:func:`with_peers`).  The column's anchor is the peer tag's smoothed position at every
   step (``Flight.anchor_track``) and its noise is the range noise plus the peer's position
   uncertainty along the line of sight, ``R = σ_r² + κ uᵀ Σ_j u`` (``Flight.range_sd``; ``u`` the
   unit vector between the solo estimates, ``Σ_j`` the peer's smoothed 3 × 3 position covariance).
3. **Choice**: per robot, the peer pass is kept where it explains the robot's *own anchor
   ranges* — the data both passes share — better than the solo pass (lower innovation NLL per
   anchor range), else the solo pass (:meth:`TeamResult.best`).  On MILUV with the ``px4``
   preset this keeps the peer pass on ifo001 and ifo003 and the solo pass on ifo002
   (docs/real_data.md).

The peer pass of robot i uses robot j's *solo* estimate, which has not seen robot i's ranges, so
no range is counted twice; what it leaves out are the correlations between the robots' errors
(shared anchors), which the factor κ ≥ 1 absorbs.  A peer whose solo filter was inconsistent
would pass its errors on as confident anchors, so each track's covariance is first scaled by
``c_j = max(1, mean NIS)`` of the peer's solo ranges (a consistent filter has E[NIS] = 1; MILUV
with the gate alone: 1.15, 1.42 and 18.5 on ifo003, whose solo run is 6 m off).  κ is chosen
without truth: the value of a grid with the least innovation NLL per range (all columns),
summed over the robots (:func:`run_team`).  All the engine's options apply to the peer columns
too (gate, Huber, the LOS / NLOS mixture).
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import rotation as rot
from jaxnav.calibrate import innovation_nll, mixture_nll
from jaxnav.config import RunConfig, preset
from jaxnav.errors import InputError
from jaxnav.filter import Estimates, run
from jaxnav.flight import Flight, place_ranges
from jaxnav.smooth import SmoothedEstimates, rts_smooth


class PeerRanges(NamedTuple):
    """Robot-to-robot range rows of one robot, shape (R,) each.

    t : time [s] on the robots' shared time base; tag : the robot's own tag id; peer : the other
    robot's name; peer_tag : its tag id; range_m : measured range [m].
    """

    t: np.ndarray
    tag: np.ndarray
    peer: np.ndarray
    peer_tag: np.ndarray
    range_m: np.ndarray


class Track(NamedTuple):
    """A robot's estimated trajectory, for the others to range to.

    t : (T,) s; position (T, 3) m; attitude (T, 4) body → navigation quaternion [w, x, y, z];
    pos_cov : (T, 3, 3) m² position covariance; tags : tag id → lever arm (3,) m, body frame.
    """

    t: np.ndarray
    position: np.ndarray
    attitude: np.ndarray
    pos_cov: np.ndarray
    tags: dict


class RobotRun(NamedTuple):
    """One robot's filter and smoother run with what it was run on."""

    flight: Flight  # as the filter saw it (prepared; with the peer columns in the peer pass)
    est: Estimates
    smoothed: SmoothedEstimates
    n_anchor_cols: int
    nll_per_range: float
    attitude: np.ndarray  # (T, 4) body → navigation [w, x, y, z] of the filter
    smoothed_attitude: np.ndarray  # (T, 4) of the smoother
    healthy: bool  # every filter step finite (Estimates.healthy) and every smoothed position finite
    anchor_nll: float  # innovation NLL per range of the anchor columns alone (the data both passes share)


class TeamResult(NamedTuple):
    """What :func:`run_team` returns: ``solo`` and ``peer`` runs by robot, the chosen κ, the NLL
    per range of every κ tried (``{κ: {robot: nll}}``), each track's consistency scale c_j, and
    per robot the pass kept (``"peers"`` or ``"solo"``, by :attr:`RobotRun.anchor_nll`)."""

    solo: dict
    peer: dict
    inflate: float
    nll: dict
    track_scale: dict
    chosen: dict

    def best(self, robot: str) -> RobotRun:
        """The run kept for ``robot``: the peer pass where it explains the robot's own anchor
        ranges better than the solo pass (lower NLL per range), else the solo pass."""
        return self.peer[robot] if self.chosen.get(robot) == "peers" else self.solo[robot]


def track_of(model, t, smoothed: SmoothedEstimates, tags: dict) -> Track:
    """The :class:`Track` of a smoothed run (``smoothed.P`` needed: ``rts_smooth(..., full_cov=True)``,
    or ``full_cov=(0, 3)``, the position block alone); the model's error state must start with δp
    (every INS model here)."""
    if smoothed.P is None:
        raise ValueError("track_of needs the smoothed covariances: rts_smooth(..., full_cov=(0, 3))")
    att = np.asarray(jax.vmap(model.attitude)(smoothed.x))
    return Track(
        np.asarray(t, float),
        np.asarray(smoothed.position),
        att,
        np.asarray(smoothed.P)[:, :3, :3],
        {str(k): np.asarray(v, float) for k, v in tags.items()},
    )


def tag_track(track: Track, tag: str, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position (N, 3) [m] of ``tag`` at times ``t`` (linear interpolation of ``p + C(q) l`` between
    the track's steps, held at its ends) and the position covariance (N, 3, 3) of the nearest step."""
    lever = jnp.asarray(track.tags[str(tag)])
    pos = np.asarray(
        jax.vmap(lambda p, q: p + rot.rotate(q, lever))(jnp.asarray(track.position), jnp.asarray(track.attitude))
    )
    out = np.stack([np.interp(t, track.t, pos[:, j]) for j in range(3)], -1)
    i = np.clip(np.searchsorted(track.t, t), 0, track.t.size - 1)
    return out, track.pos_cov[i]


def peer_columns(peers: PeerRanges, tracks: dict) -> list[tuple[str, str, str]]:
    """The sorted (own tag, peer robot, peer tag) columns of the rows whose peer has a track."""
    return sorted(
        {(str(a), str(q), str(b)) for a, q, b in zip(peers.tag, peers.peer, peers.peer_tag) if str(q) in tracks}
    )


def with_peers(
    flight: Flight,
    peers: PeerRanges,
    tracks: dict,
    own_tags: dict,
    own_position: np.ndarray,
    sigma_r: float,
    inflate: float = 1.0,
) -> tuple[Flight, list]:
    """The flight with one range column per (own tag, peer, peer tag) appended (module docstring).

    flight : the robot's (prepared) flight with its M anchor columns.  peers : its robot-to-robot
    rows.  tracks : peer name → :class:`Track`.  own_tags : own tag id → lever arm (3,) m.
    own_position : (T, 3) the robot's solo estimate on ``flight.t`` (for the line of sight u).
    sigma_r : white range noise 1-σ [m] of the peer columns.  inflate : κ on the peer's covariance.

    Returns ``(flight with M + C columns, anchor_track, range_sd and lever arms set; the C columns)``.
    """
    for name in ("t", "range_m"):
        v = np.asarray(getattr(peers, name), float)
        if not np.all(np.isfinite(v)):
            raise InputError(
                f"{int((~np.isfinite(v)).sum())} robot-to-robot row(s) have a non-finite {name}; "
                "drop those rows (miluv_peer_ranges does)",
                field=f"peers.{name}",
            )
    cols = peer_columns(peers, tracks)
    if not cols:
        raise InputError("no robot-to-robot range has a peer with a track; give the peers' tracks", field="tracks")
    missing = sorted({a for a, _, _ in cols} - set(map(str, own_tags)))
    if missing:
        raise InputError(f"own tag(s) {missing} have no lever arm; add them to own_tags", field="own_tags")
    t = np.asarray(flight.t, float)
    T, M, C = t.size, int(flight.anchors.shape[0]), len(cols)
    index = {c: k for k, c in enumerate(cols)}
    keep = np.asarray([str(q) in tracks for q in peers.peer], bool)
    col = np.asarray(
        [index[(str(a), str(q), str(b))] for a, q, b in zip(peers.tag[keep], peers.peer[keep], peers.peer_tag[keep])],
        int,
    )
    rng, msk, _ = place_ranges(t, np.asarray(peers.t, float)[keep], col, np.asarray(peers.range_m, float)[keep], C)
    track = np.zeros((T, C, 3))
    sd = np.zeros((T, C))
    for k, (_a, q, b) in enumerate(cols):
        p, cov = tag_track(tracks[q], b, t)
        u = p - np.asarray(own_position, float)
        u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-9)
        sd[:, k] = np.sqrt(sigma_r**2 + inflate * np.einsum("ti,tij,tj->t", u, cov, u))
        track[:, k] = p
    dtype = flight.ranges.dtype
    lever0 = np.broadcast_to(np.zeros(3) if flight.lever_arm is None else np.asarray(flight.lever_arm), (M, 3))
    lever = np.concatenate([lever0, np.stack([np.asarray(own_tags[a], float) for a, _, _ in cols])])
    fixed = np.broadcast_to(np.asarray(flight.anchors, float), (T, M, 3))
    old_sd = np.zeros((T, M)) if flight.range_sd is None else np.asarray(flight.range_sd, float)
    fl = flight._replace(
        ranges=jnp.concatenate([flight.ranges, jnp.asarray(rng, dtype)], 1),
        range_mask=jnp.concatenate([flight.range_mask, jnp.asarray(msk)], 1),
        anchors=jnp.concatenate([jnp.asarray(flight.anchors), jnp.asarray(track.mean(0), flight.anchors.dtype)]),
        lever_arm=jnp.asarray(lever, dtype),
        anchor_track=jnp.asarray(np.concatenate([fixed, track], 1), dtype),
        range_sd=jnp.asarray(np.concatenate([old_sd, sd], 1), dtype),
    )
    return fl, cols


def consistency_scale(est: Estimates, mask) -> float:
    """``max(1, mean NIS)`` over the ranges present: how much a run's predicted range variances
    understate its innovations (1 for a consistent filter)."""
    m = np.asarray(mask, bool)
    return max(1.0, float(np.mean(np.asarray(est.nis)[m]))) if m.any() else 1.0


def nll_per_range(est: Estimates, mask, params) -> float:
    """Innovation NLL per range of a run under its own range model: the LOS / NLOS mixture's when
    ``params.nlos_prob`` is set (> 0), else the capped Gaussian one (:mod:`jaxnav.calibrate`)."""
    n = max(int(np.sum(np.asarray(mask))), 1)
    if params.nlos_prob is not None and float(np.max(np.asarray(params.nlos_prob))) > 0:
        v = mixture_nll(est, mask, params.nlos_prob, params.nlos_mean, params.nlos_sd)
    else:
        v = innovation_nll(est, mask, float(np.asarray(params.gate)) if np.isfinite(np.asarray(params.gate)) else 16.0)
    return float(v) / n


def _filter_and_smooth(model, params, flight, x0, P0, n_anchor_cols, tags=None):
    """One robot's run; the stored covariances (T·n² floats each) are dropped once used, so a team
    and a κ grid stay in memory.  Returns ``(RobotRun, Track or None)``, the track with ``tags``."""
    from jaxnav.health import head, pad_to_bucket

    T = int(flight.t.shape[0])
    # the robots' flights padded to a shared bucket length share one compiled filter and smoother
    est = run(model, params, pad_to_bucket(flight), x0, P0, full_cov=True, store_predictions=True)
    sm = rts_smooth(model, est, full_cov=(0, 3) if tags is not None else False)  # a track needs δp's block
    est, sm = head((est._replace(P=None, x_pred=None, P_pred=None, F=None), sm), T)
    track = None if tags is None else track_of(model, flight.t, sm, tags)
    att = [np.asarray(jax.vmap(model.attitude)(x)) for x in (est.x, sm.x)]
    ok = bool(np.all(np.asarray(est.healthy)) and np.all(np.isfinite(np.asarray(sm.position))))
    anchors_only = jnp.asarray(flight.range_mask) & (jnp.arange(flight.range_mask.shape[1]) < n_anchor_cols)
    return RobotRun(
        flight,
        est,
        sm._replace(P=None),
        n_anchor_cols,
        nll_per_range(est, flight.range_mask, params),
        *att,
        ok,
        nll_per_range(est, anchors_only, params),
    ), track


def solo(flight: Flight, cfg: RunConfig, model_name: str = "eskf", n_extra: int = 0, sigma_extra=None, prep=None):
    """A robot's prepared flight, model, parameters and start (as :func:`jaxnav.pipeline.run_methods`
    builds them), with room for ``n_extra`` more range columns of 1-σ ``sigma_extra`` [m].
    ``prep``: the flight's :func:`jaxnav.pipeline.prepare_flight` result, when it was made already.

    Returns ``(prepared flight, model, params (white σ_r), x0, P0, calibrated σ_r (M,))``."""
    from jaxnav.pipeline import MODELS, build_model, initial_state, prepare_flight, white_sigma_r

    prep = prepare_flight(flight, cfg) if prep is None else prep
    fl, cal, params = prep.flight, prep.calibration, prep.params
    cfg = cfg if prep.config is None else prep.config
    M = int(fl.anchors.shape[0])
    sr = np.broadcast_to(np.asarray(cal.sigma_r, float), (M,))
    if n_extra:
        s = float(np.median(sr)) if sigma_extra is None else float(sigma_extra)
        sr = np.concatenate([sr, np.full(n_extra, s)])
    model = build_model(model_name, cfg, M + n_extra, heights=True, sigma_r=sr)
    params = params._replace(sigma_r=jnp.asarray(sr, params.sigma_r.dtype))
    x0, P0 = initial_state(model, MODELS[model_name].dim, params, cal, cfg, fl.accel.dtype)
    return fl, model, white_sigma_r(cfg, params), x0, P0, np.broadcast_to(np.asarray(cal.sigma_r, float), (M,))


def run_team(
    flights: dict,
    peers: dict,
    tags: dict,
    cfg: RunConfig | None = None,
    inflate: float | Sequence[float] = (1.0, 2.0, 4.0, 8.0),
    model_name: str = "eskf",
    nis_scale: bool = True,
    progress: Optional[Callable[[str], None]] = None,
) -> TeamResult:
    """Both passes (module docstring) for a team of robots on one time base.

    flights : robot → :class:`~jaxnav.flight.Flight` (raw, as :func:`jaxnav.io.dataset.to_flight`
    gives it; each is prepared as ``run_methods`` prepares it).  peers : robot →
    :class:`PeerRanges`.  tags : robot → {tag id: lever arm (3,) m}.  cfg : one configuration for
    all (default ``px4``).  inflate : κ, or a grid of κ from which the least summed NLL per range is
    taken (no truth).  nis_scale : scale each track's covariance by its solo run's
    :func:`consistency_scale` (module docstring).  Returns :class:`TeamResult`; each robot's peer pass is its own filter run,
    so per-robot failures are the usual health reports of the engine, not hidden.
    """
    cfg = preset("px4") if cfg is None else cfg
    grid = [float(inflate)] if np.isscalar(inflate) else [float(k) for k in inflate]
    if not grid or min(grid) <= 0:
        raise InputError(f"inflate must be > 0, got {inflate}", field="inflate")
    unknown = sorted(set(peers) - set(flights))
    if unknown:
        raise InputError(f"peer ranges for robot(s) {unknown} without a flight", field="peers")
    no_tags = sorted(set(flights) - set(tags))
    if no_tags:
        raise InputError(
            f"robot(s) {no_tags} have no tag lever arms; give tags[robot] = {{tag id: (3,) m}} "
            "(MILUV: the dataset's meta['tags'])",
            field="tags",
        )
    from jaxnav.pipeline import prepare_flight

    solo_runs, tracks, scale, preps = {}, {}, {}, {}
    for r, f in flights.items():
        if progress is not None:
            progress(f"{r} solo")
        preps[r] = prepare_flight(f, cfg)  # once per robot: both passes start from it
        fl, model, params, x0, P0, sr = solo(f, cfg, model_name, prep=preps[r])
        solo_runs[r], tr = _filter_and_smooth(model, params, fl, x0, P0, int(fl.anchors.shape[0]), tags[r])
        scale[r] = consistency_scale(solo_runs[r].est, fl.range_mask) if nis_scale else 1.0
        tracks[r] = tr._replace(pos_cov=tr.pos_cov * scale[r])
    setup = {}  # each robot's peer-pass model and start, the same for every κ
    for r, f in flights.items():
        if r in peers:
            others = {q: tr for q, tr in tracks.items() if q != r}
            fl, model, params, x0, P0, sr = solo(f, cfg, model_name, len(peer_columns(peers[r], others)), prep=preps[r])
            sw = float(np.median(np.asarray(params.sigma_r)[: sr.size]))
            setup[r] = (others, fl, model, params, x0, P0, sr.size, sw)
    best, best_runs, nll = None, None, {}
    for k in grid:
        runs, nll[k] = {}, {}
        for r, (others, fl, model, params, x0, P0, m, sw) in setup.items():
            if progress is not None:
                progress(f"{r} peers κ={k:g}")
            flp, _ = with_peers(fl, peers[r], others, tags[r], np.asarray(solo_runs[r].smoothed.position), sw, k)
            runs[r], _ = _filter_and_smooth(model, params, flp, x0, P0, m)
            nll[k][r] = runs[r].nll_per_range
        if best is None or sum(nll[k].values()) < sum(nll[best].values()):
            best, best_runs = k, runs
    chosen = {
        r: "peers"
        if r in best_runs and best_runs[r].healthy and best_runs[r].anchor_nll < solo_runs[r].anchor_nll
        else "solo"
        for r in flights
    }
    return TeamResult(solo_runs, best_runs, best, nll, scale, chosen)
