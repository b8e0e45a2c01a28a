"""Health of a filter run: per-step checks, located to the first bad step, and a policy.

The engine (:func:`jaxnav.filter.run`) flags every step whose state or covariance is non-finite
(``Estimates.healthy``).  This module adds, from what the engine returns:

* **variance** — every ``P_diag`` entry ≥ ``−tol · max P_diag`` (a negative variance means P is not
  positive semi-definite; cheap, always on);
* **quaternion** — the attitude quaternion of the state has ``| |q| − 1 | ≤ QUAT_TOL``;
* **symmetry** and **psd** — ``max |P − Pᵀ| ≤ tol · max |P|`` and ``λ_min(P) ≥ −tol · λ_max(P)``
  per step, from the full covariance: read from ``Estimates.P`` when the run kept it
  (``full_cov=True``, as the smoother does), else by re-running the filter chunk by chunk with
  ``full_cov=True`` on demand (:func:`check_covariance`; memory ``chunk · n²`` floats).

``tol = TOL_FACTOR · n · eps(dtype)``: the models with a quaternion state (``basic``,
``two_level``) have a singular P by construction (no variance along q, zero error states after a
reset), so a round-off negative eigenvalue of ``~n · eps · λ_max`` is healthy; anything beyond is not.

Policies (:data:`POLICIES`), chosen by the caller (``run_methods(..., health=...)``):

``"raise"``  :class:`jaxnav.errors.FilterHealthError` naming the method, the first bad step, its
             time and what went wrong.
``"report"`` the run is returned as it is, with a report dict (:func:`check`) saying where it went
             bad — positions may then hold NaN, but never silently.
``"repair"`` covariance reset: the flight is split at the first bad step ``k`` and the filter is
             re-run from the last healthy posterior ``x_{k−1}`` with ``P`` reset to the initial
             covariance ``P0``, propagated over step ``k−1`` (or held there, when that IMU sample
             is what broke the run; or with the measurements of step ``k`` left out, when they did),
             repeatedly, up to ``max_repairs`` times.  Every repair is listed in the report.

A re-run keeps the flight length (the tail is padded with masked steps) so that it reuses the
compiled filter.  The re-acquisition clock of ``FilterParams.recover_after`` restarts at a split.
"""

from __future__ import annotations

from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import filter as kf
from jaxnav.errors import FilterHealthError, InputError
from jaxnav.flight import Flight, bucket_length, head, pad_to_bucket  # noqa: F401 (re-exported)
from jaxnav.flight import pad_slice as _pad_slice

POLICIES = ("raise", "report", "repair")
#: Quaternion norms further than this from 1 are unhealthy (the models renormalise every step).
QUAT_TOL = 1e-3
#: Relative tolerance of the symmetry / PSD / variance checks, in units of ``n · eps(dtype)``.
TOL_FACTOR = 10.0
CHECKS = ("finite", "variance", "quaternion", "symmetry", "psd")
_WHAT = {
    "finite": "non-finite state or covariance (NaN/inf)",
    "variance": "negative variance on the covariance diagonal (P not positive semi-definite)",
    "quaternion": "attitude quaternion not of unit norm",
    "symmetry": "covariance not symmetric",
    "psd": "covariance not positive semi-definite (negative eigenvalue)",
}


def check_policy(policy: str) -> str:
    """``policy`` if it is one of :data:`POLICIES`, else :class:`InputError`."""
    if policy not in POLICIES:
        raise InputError(f"unknown health policy {policy!r}; choose one of {', '.join(POLICIES)}", field="health")
    return policy


def tolerance(dtype, n: int) -> float:
    """The relative tolerance ``TOL_FACTOR · n · eps`` of the covariance checks."""
    return TOL_FACTOR * n * float(np.finfo(np.dtype(dtype)).eps)


# ----------------------------------------------------------------------------------------------
# per-step checks


def _first(bad: np.ndarray) -> int:
    return int(np.argmax(bad)) if bad.size and bool(bad.any()) else -1


def step_flags(est: kf.Estimates, model=None) -> dict[str, np.ndarray]:
    """Per-step ``(T,)`` bool arrays, True where a check fails, from what the engine returned.

    ``finite`` (engine flag), ``variance`` (P_diag), ``quaternion`` (needs ``model``), and
    ``symmetry`` / ``psd`` when ``est.P`` holds the full (T, n, n) covariance.
    """
    healthy = np.asarray(est.healthy, bool)
    T = healthy.shape[0]
    pd = np.asarray(est.P_diag)
    n = pd.shape[-1]
    tol = tolerance(pd.dtype, n)
    with np.errstate(all="ignore"):
        scale = np.nanmax(np.where(np.isfinite(pd), np.abs(pd), np.nan), axis=1, initial=0.0)
        flags = {
            "finite": ~healthy,
            "variance": healthy & (np.nanmin(np.where(np.isfinite(pd), pd, 0.0), axis=1, initial=0.0) < -tol * scale),
        }
    if model is not None:
        q = np.asarray(jax.vmap(model.attitude)(jnp.asarray(est.x)))
        if q.ndim == 2 and q.shape[1] == 4:
            with np.errstate(all="ignore"):
                off = np.abs(np.linalg.norm(q.astype(float), axis=1) - 1.0) > QUAT_TOL
            flags["quaternion"] = healthy & off
    if est.P is not None and est.P.ndim == 3 and est.P.shape[-1] == n and est.P.shape[0] == T:
        sym, psd = covariance_flags(np.asarray(est.P))
        flags["symmetry"] = healthy & sym
        flags["psd"] = healthy & psd
    return flags


def covariance_flags(P: np.ndarray, tol: Optional[float] = None) -> tuple[np.ndarray, np.ndarray]:
    """``(asymmetric, not_psd)`` per step of a (T, n, n) stack of finite covariances."""
    P = np.asarray(P)
    T, n = P.shape[0], P.shape[-1]
    tol = tolerance(P.dtype, n) if tol is None else tol
    asym = np.zeros(T, bool)
    not_psd = np.zeros(T, bool)
    block = max(1, 2**22 // max(n * n, 1))  # ~32 MB of float64 per block
    for a in range(0, T, block):
        P64 = P[a : a + block].astype(np.float64)
        finite = np.array(np.isfinite(P64).all(axis=(1, 2)), dtype=bool)
        P64 = np.where(finite[:, None, None], P64, 0.0)
        scale = np.abs(P64).max(axis=(1, 2))
        PT = np.swapaxes(P64, 1, 2)
        asym[a : a + block] = finite & (np.abs(P64 - PT).max(axis=(1, 2)) > tol * scale)
        ev = np.linalg.eigvalsh(0.5 * (P64 + PT))
        not_psd[a : a + block] = finite & (ev[:, 0] < -tol * np.maximum(ev[:, -1], 0.0))
    return asym, not_psd


def _describe(flags: dict, k: int, est: kf.Estimates) -> str:
    failed = [c for c in CHECKS if c in flags and flags[c][k]]
    text = "; ".join(_WHAT[c] for c in failed)
    if "variance" in failed:
        pd = np.asarray(est.P_diag[k])
        j = int(np.nanargmin(pd))
        text += f" (P[{j},{j}] = {float(pd[j]):.3g})"
    if "finite" in failed:
        x = np.asarray(est.x[k])
        nx = int((~np.isfinite(x)).sum())
        text += f" ({nx} of {x.size} state entries non-finite)" if nx else " (in the covariance)"
    return text


def check(
    est: kf.Estimates,
    flight: Optional[Flight] = None,
    model=None,
    *,
    name: str = "filter",
    extra: Optional[dict] = None,
) -> dict:
    """The health report of one run (``report`` policy): a JSON-serialisable dict.

    Keys: ``method``, ``healthy``, ``n_steps``, ``first_bad`` (step index, −1 if none),
    ``time_s`` (``flight.t`` at that step, or None), ``problem`` (what went wrong, or None),
    ``n_bad_steps``, ``checks`` (first bad step per check; None where the check was not run),
    ``min_variance`` (smallest finite P_diag entry), ``repairs`` (empty; see :func:`run_checked`).
    ``extra`` per-step flags (e.g. from :func:`check_covariance`) are merged in.
    """
    flags = step_flags(est, model)
    for key, arr in (extra or {}).items():
        flags[key] = flags.get(key, np.zeros_like(arr)) | np.asarray(arr, bool)
    T = int(np.asarray(est.healthy).shape[0])
    anybad = np.zeros(T, bool)
    for arr in flags.values():
        anybad |= arr
    k = _first(anybad)
    pd = np.asarray(est.P_diag)
    finite_pd = pd[np.isfinite(pd)]
    t = None if flight is None else np.asarray(flight.t)
    return {
        "method": name,
        "healthy": k < 0,
        "n_steps": T,
        "first_bad": k,
        "time_s": None if (k < 0 or t is None) else float(t[k]),
        "problem": None if k < 0 else _describe(flags, k, est),
        "n_bad_steps": int(anybad.sum()),
        "checks": {c: (_first(flags[c]) if c in flags else None) for c in CHECKS},
        "min_variance": float(finite_pd.min()) if finite_pd.size else None,
        "repairs": [],
    }


def health_error(report: dict) -> FilterHealthError:
    """The one-line :class:`FilterHealthError` of an unhealthy report."""
    when = "" if report.get("time_s") is None else f" (t = {report['time_s']:.6g} s)"
    msg = (
        f"{report['method']}: filter unhealthy at step {report['first_bad']}{when}: {report['problem']}; "
        f"{report['n_bad_steps']} of {report['n_steps']} steps affected. Check the inputs near that time, "
        "or run with health='repair' to reset the covariance there and continue"
    )
    if report.get("repairs"):
        msg += f" ({len(report['repairs'])} repair(s) tried)"
    return FilterHealthError(msg)


def enforce(report: dict, policy: str) -> dict:
    """Raise :func:`health_error` under the ``raise`` policy if the report is unhealthy; return it."""
    check_policy(policy)
    if policy == "raise" and not report["healthy"]:
        raise health_error(report)
    return report


# ----------------------------------------------------------------------------------------------
# full covariance check on demand (chunked re-run with full_cov=True)

_predict = jax.jit(kf.predict, static_argnums=0)


def _drop_measurements(flight: Flight, k: int) -> Flight:
    """The flight with every measurement of step ``k`` left out (masks False and values 0: the
    engine multiplies a zero gain by the value, so a NaN must not stay there either)."""
    new = {}
    for name in Flight._fields:
        if not name.endswith("_mask") or getattr(flight, name) is None:
            continue
        value = "ranges" if name == "range_mask" else name[: -len("_mask")]
        new[name] = getattr(flight, name).at[k].set(False)
        if getattr(flight, value, None) is not None:
            new[value] = getattr(flight, value).at[k].set(0)
    if flight.readings is not None:
        new["readings"] = {
            n: r._replace(value=r.value.at[k].set(0), mask=r.mask.at[k].set(False)) for n, r in flight.readings.items()
        }
    return flight._replace(**new)


def _u_dt(flight: Flight, k: int, dtype):
    """IMU input and step length of the prediction from step k to k+1."""
    u = jnp.concatenate([flight.accel[k], flight.gyro[k]]).astype(dtype)
    dt = (flight.t[k + 1] - flight.t[k]).astype(dtype)
    return u, dt


def check_covariance(model, params, flight: Flight, x0, P0, *, chunk: int = 4096) -> dict:
    """Full per-step symmetry and PSD flags of a run, by re-running it with ``full_cov=True`` in
    chunks of ``chunk`` steps (memory ``chunk · n²`` floats; each chunk starts from the prior the
    previous one predicts, so the run is the one :func:`jaxnav.filter.run` makes).

    Returns ``{"symmetry": (T,) bool, "psd": (T,) bool, "min_eig_rel": (T,) float}`` (True = bad;
    ``min_eig_rel`` is ``λ_min / λ_max`` per step, NaN where P is not finite).
    """
    T = int(flight.t.shape[0])
    chunk = max(2, min(int(chunk), T))
    sym = np.zeros(T, bool)
    psd = np.zeros(T, bool)
    rel = np.full(T, np.nan)
    x, P = x0, P0
    for a in range(0, T, chunk):
        sub = _pad_slice(flight, a, chunk)
        est = kf.run(model, params, sub, x, P, full_cov=True)
        n_real = min(chunk, T - a)
        Ps = np.asarray(est.P[:n_real])
        s, p = covariance_flags(Ps)
        sym[a : a + n_real], psd[a : a + n_real] = s, p
        P64 = Ps.astype(np.float64)
        ok = np.isfinite(P64).all(axis=(1, 2))
        if ok.any():
            ev = np.linalg.eigvalsh(0.5 * (P64[ok] + np.swapaxes(P64[ok], 1, 2)))
            with np.errstate(all="ignore"):
                rel[a : a + n_real][ok] = ev[:, 0] / np.abs(ev[:, -1])
        if a + n_real < T:
            u, dt = _u_dt(flight, a + n_real - 1, x0.dtype)
            x, P, _ = _predict(model, params, est.x[n_real - 1], est.P[n_real - 1], u, dt)
    return {"symmetry": sym, "psd": psd, "min_eig_rel": rel}


# ----------------------------------------------------------------------------------------------
# run with a policy


def _first_bad(est, model, extra=None) -> tuple[int, dict]:
    flags = step_flags(est, model)
    for key, arr in (extra or {}).items():
        flags[key] = flags.get(key, np.zeros_like(arr)) | np.asarray(arr, bool)
    bad = np.zeros(np.asarray(est.healthy).shape[0], bool)
    for arr in flags.values():
        bad |= arr
    return _first(bad), flags


def _concat(pieces: list, T: int):
    """Concatenate per-step Estimates pieces ``(offset, est, n)`` into one of length T."""
    fields = kf.Estimates._fields
    out: dict[str, Any] = {}
    for f in fields:
        vals = [getattr(e, f) for _, e, _ in pieces]
        if vals[0] is None:
            out[f] = None
            continue
        out[f] = jax.tree_util.tree_map(
            lambda *v: jnp.concatenate([a[:n] for a, (_, _, n) in zip(v, pieces)], axis=0), *vals
        )
    est = kf.Estimates(**out)
    assert est.x.shape[0] == T
    return est


def run_checked(
    model,
    params,
    flight: Flight,
    x0,
    P0,
    *,
    policy: str = "report",
    name: str = "filter",
    full_check: bool = False,
    max_repairs: int = 10,
    chunk: int = 4096,
    full_cov=False,
    store_predictions: bool = False,
    reacquire=None,
) -> tuple[kf.Estimates, dict]:
    """:func:`jaxnav.filter.run` with the health check and a policy.

    Parameters
    ----------
    model, params, flight, x0, P0, full_cov, store_predictions : as :func:`jaxnav.filter.run`.
    policy : ``"raise"``, ``"report"`` or ``"repair"`` (see the module docstring).
    name : the method name used in the report and the error.
    full_check : also check symmetry and positive semi-definiteness of the full covariance at
        every step (free when ``full_cov=True``; else a chunked re-run, :func:`check_covariance`).
    max_repairs : the most covariance resets tried under ``repair``.
    reacquire : None, or a :class:`jaxnav.acquire.Reacquirer`: after each healthy piece of the run
        it is asked whether the filter lost lock and from which state to restart (under every
        policy; its restarts are listed in ``repairs`` with ``kind`` ``"re-acquisition"``).

    Returns
    -------
    (Estimates, report)
        The report is :func:`check`'s dict of the *original* run (``first_bad``, ``problem``…),
        with ``repairs`` (one dict per reset or re-acquisition: ``kind``, ``step``, ``time_s``,
        ``problem``, ``restart``) and, after repairs, ``healthy`` / ``healthy_after_repair`` for
        the returned estimates.

    Raises
    ------
    FilterHealthError
        Under ``raise`` when the run is unhealthy; under ``repair`` when it cannot be repaired
        (a non-finite initial state, or ``max_repairs`` exhausted).
    """
    check_policy(policy)
    T = int(flight.t.shape[0])
    kw = dict(full_cov=full_cov, store_predictions=store_predictions)
    need_full = full_check and full_cov is not True

    def one(fl, xs, Ps):
        est = kf.run(model, params, fl, xs, Ps, **kw)
        extra = check_covariance(model, params, fl, xs, Ps, chunk=chunk) if need_full else None
        if extra is not None:
            extra = {"symmetry": extra["symmetry"], "psd": extra["psd"]}
        return est, extra

    est, extra = one(flight, x0, P0)
    report = check(est, flight, model, name=name, extra=extra)
    if not report["healthy"] and policy == "raise":
        raise health_error(report)
    fix_health = policy == "repair"
    if reacquire is None and (report["healthy"] or not fix_health):
        return est, report

    # ---- repair: split at the first bad step, reset P to P0, re-run from the last healthy posterior;
    # ---- re-acquisition: split where the filter lost lock, re-run from the reacquirer's state
    t = np.asarray(flight.t)
    pieces: list = []  # (offset, estimates, steps kept)
    links: dict = {}  # step k-1 -> (prior at k, its covariance, F) that the restart at k used
    repairs = report["repairs"]
    n_resets = 0
    start, cur, cur_extra = 0, est, extra
    last_x = x_piece = x0  # the last healthy posterior; the prior the current piece started from
    masked_at = -1
    while True:
        n_left = T - start
        k, flags = _first_bad(cur, model, cur_extra) if fix_health else (-1, {})
        if k < 0 or k >= n_left:  # healthy to the end (the padded tail does not count)
            r = reacquire(cur, start, n_left, x_piece) if reacquire is not None else None
            if r is not None:
                K, xs, Ps, notes = r
                repairs += [{"kind": "re-acquisition", **note} for note in notes]
                if K >= start:
                    if K > start:
                        pieces.append((start, cur, K - start))
                    if K > 0:  # a restart is a new start: F = 0 passes no information back across it
                        links[K - 1] = (xs, Ps, jnp.zeros_like(Ps))
                    start, last_x, x_piece = K, xs, xs
                    cur, cur_extra = one(_pad_slice(flight, start, T), xs, Ps)
                    continue
            pieces.append((start, cur, n_left))
            break
        K = start + k
        problem = _describe(flags, k, cur)
        if n_resets >= max_repairs:
            raise health_error(
                {
                    **report,
                    "first_bad": K,
                    "time_s": float(t[K]),
                    "problem": f"{problem} (still, after {n_resets} repairs)",
                }
            )
        if k > 0:
            pieces.append((start, cur, k))
            last_x = cur.x[k - 1]
        if not bool(jnp.all(jnp.isfinite(last_x))):
            raise health_error(
                {**report, "problem": f"{report['problem']} (the initial state is not finite: nothing to restart from)"}
            )
        mask = False
        if k > 0:  # restart at K from the healthy posterior at K-1, P reset to P0
            u, dt = _u_dt(flight, K - 1, x0.dtype)
            xs, Ps, F = _predict(model, params, last_x, P0, u, dt)
            how = "propagated from the last healthy step with P = P0"
            if not bool(jnp.all(jnp.isfinite(xs)) & jnp.all(jnp.isfinite(Ps)) & jnp.all(jnp.isfinite(F))):
                xs, Ps, F = last_x, P0, jnp.eye(P0.shape[0], dtype=P0.dtype)
                how = "held at the last healthy state with P = P0 (its IMU sample is unusable)"
        elif masked_at != K:  # the first step of a restart is bad again: leave its ranges out
            xs, Ps, mask, masked_at = last_x, P0, True, K
            F = jnp.eye(P0.shape[0], dtype=P0.dtype)
            how = "held at the last healthy state with P = P0, the measurements of this step left out"
        else:
            raise health_error(
                {
                    **report,
                    "first_bad": K,
                    "time_s": float(t[K]),
                    "problem": f"{problem} (even with P = P0 and the step's measurements left out)",
                }
            )
        repairs.append(
            {"kind": "covariance reset", "step": K, "time_s": float(t[K]), "problem": problem, "restart": how}
        )
        n_resets += 1
        if K > 0:
            links[K - 1] = (xs, Ps, F)
        start, x_piece = K, xs
        sub = _pad_slice(flight, start, T)
        if mask:
            sub = _drop_measurements(sub, 0)
        cur, cur_extra = one(sub, xs, Ps)
    if len(pieces) == 1 and pieces[0][1] is est:  # lock held (or was not re-acquired): the run as it was
        return est, report
    out = _concat(pieces, T) if len(pieces) > 1 else pieces[0][1]
    if out.x_pred is not None and links:  # the smoother must see the priors the restarts used
        ks = jnp.asarray(sorted(links))
        xp = jnp.stack([links[k][0] for k in sorted(links)])
        Pp = jnp.stack([links[k][1] for k in sorted(links)])
        Fk = jnp.stack([links[k][2] for k in sorted(links)])
        out = out._replace(
            x_pred=out.x_pred.at[ks].set(xp.astype(out.x_pred.dtype)),
            P_pred=out.P_pred.at[ks].set(Pp.astype(out.P_pred.dtype)),
            F=out.F.at[ks].set(Fk.astype(out.F.dtype)),
        )
    after = check(out, flight, model, name=name)
    if n_resets == 0:  # only re-acquired: the report describes the returned run
        report = {**after, "repairs": repairs}
        if not after["healthy"] and policy == "raise":
            raise health_error(report)
        return out, report
    report.update(healthy=after["healthy"], healthy_after_repair=after["healthy"])
    if not after["healthy"]:
        raise health_error({**after, "repairs": repairs})
    return out, report


# ----------------------------------------------------------------------------------------------
# the methods of jaxnav.pipeline


def run_filter(
    model,
    params,
    flight: Flight,
    x0,
    P0,
    *,
    policy: str = "report",
    name: str = "filter",
    smoothed: bool = False,
    reacquire=None,
):
    """One filter method of :func:`jaxnav.pipeline.run_methods` under a health policy (and, with
    ``reacquire``, re-acquisition after a lost lock: :func:`run_checked`).

    Returns ``(estimates, position (T, 3) ndarray, first_bad, report, attitude (T, 4) ndarray)``;
    ``first_bad`` is the first unhealthy step of the returned estimates (−1 if none; for the
    smoothed method also the first non-finite smoothed position); ``attitude`` is the body →
    navigation quaternion ``[w, x, y, z]`` of the filtered (or smoothed) states.
    """
    import jax

    if smoothed:
        from jaxnav.smooth import rts_smooth

        est, report = run_checked(
            model,
            params,
            flight,
            x0,
            P0,
            policy=policy,
            name=name,
            full_cov=True,
            store_predictions=True,
            full_check=True,
            reacquire=reacquire,
        )
        sm = rts_smooth(model, est)
        pos, xs = np.asarray(sm.position), sm.x
    else:
        est, report = run_checked(model, params, flight, x0, P0, policy=policy, name=name, reacquire=reacquire)
        pos, xs = np.asarray(est.position), est.x
    att = np.asarray(jax.vmap(model.attitude)(xs))
    bad = kf.first_unhealthy(est)
    if bad < 0 and not np.all(np.isfinite(pos)):
        bad = int(np.argmax(~np.all(np.isfinite(pos), axis=1)))
        if report["healthy"]:
            report.update(
                healthy=False,
                first_bad=bad,
                problem="non-finite smoothed position",
                time_s=float(np.asarray(flight.t)[bad]),
                n_bad_steps=int((~np.isfinite(pos).all(1)).sum()),
            )
            enforce(report, policy)
    return est, pos, bad, report, att


def check_positions(
    position: np.ndarray, valid: np.ndarray, t=None, *, policy: str = "report", name: str = "uwb_only"
) -> tuple[np.ndarray, dict]:
    """Health of a position-only method (multilateration): non-finite positions where ``valid``.

    Under ``repair`` those steps are marked invalid.  Returns ``(valid, report)``.
    """
    check_policy(policy)
    pos = np.asarray(position)
    valid = np.asarray(valid, bool)
    bad = valid & ~np.isfinite(pos).all(axis=1)
    k = _first(bad)
    report: dict[str, Any] = {
        "method": name,
        "healthy": k < 0,
        "n_steps": int(pos.shape[0]),
        "first_bad": k,
        "time_s": None if (k < 0 or t is None) else float(np.asarray(t)[k]),
        "problem": None if k < 0 else "non-finite position where a fix is marked valid",
        "n_bad_steps": int(bad.sum()),
        "checks": {"finite": k},
        "min_variance": None,
        "repairs": [],
    }
    if k >= 0 and policy == "raise":
        raise health_error(report)
    if k >= 0 and policy == "repair":
        valid = valid & ~bad
        report["repairs"].append(
            {
                "step": k,
                "time_s": report["time_s"],
                "problem": report["problem"],
                "restart": f"{int(bad.sum())} fix(es) marked invalid",
            }
        )
        report["healthy"] = True
        report["healthy_after_repair"] = True
    return valid, report
