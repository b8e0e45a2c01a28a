"""Lost lock and re-acquisition: a filter that has diverged is found from its own range innovations
and restarted from the most likely of a bank of headings and positions.

Lock
----
A filter holds lock while its range innovations agree with their predicted variance: the median
of ``|y| / √S`` over the ranges of the last ``span_s`` seconds (at least ``n_ranges`` of them, all
anchors together) stays at or below ``z_lost``.  The median of ``|N(0, 1)|`` is 0.67; a minority of
NLOS ranges or gross outliers moves the median little, so the statistic flags a filter whose
*position* disagrees with most ranges.  ``S`` rather than the range noise: a filter that knows it
is uncertain (a large P, the NLOS mixture) is not lost.  Gravity fixes roll and pitch at the start
but not the heading, and every preset assumes a heading near zero: a vehicle that starts facing
another direction integrates its first accelerations the wrong way, and its innovations show it
once it moves.  A filter that drifted during an outage, or started from a wrong fix, shows it the
same way.

Re-acquisition
--------------
The restart step ``K`` is where the last window before the lost one with a median ≤ ``z_ok``
ended, where the drift was still small.  The hypotheses at ``K``:

* the filter's own position and velocity there;
* the multilateration fix nearest ``K`` (within ``fix_window_s``) and the velocity of the fixes
  around it, when there is one;
* both reflected in the anchors' plane (:func:`mirror`);

each with the filter's attitude turned about the vertical by each of ``n_headings`` headings (0,
30, …, 330° by default), started from the configuration's initial covariance ``P0`` and run,
vmapped, over the next ``window_s``.  The most likely one (robust innovation NLL,
:func:`jaxnav.calibrate.innovation_nll`) replaces the run from ``K`` on when it beats the run as it
was, over the same window, by ``margin`` nats per range; otherwise the run is kept, the lost lock
stays in its health report and the next episode is examined.  A heading that is wrong at ``K``
was often wrong from the start: the piece of the run is also run again from its own start under
each heading, and that wins when it explains the ranges up to ``K + window_s`` better than the
run re-acquired at ``K``.  A restart that loses lock again is re-acquired again, up to
``max_restarts`` times.  The smoother sees a restart as the start of a new run (no information
crosses it backwards).
"""

from __future__ import annotations

from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav import filter as kf
from jaxnav import rotation as rot
from jaxnav.calibrate import innovation_nll
from jaxnav.flight import Flight, bucket_length, pad_slice


class LockParams(NamedTuple):
    """Settings of lost-lock detection and re-acquisition (see the module docstring).

    z_lost : the windowed median of ``|y|/√S`` beyond which lock is lost.

    z_ok : the windowed median of a run that still holds lock (about twice that of an exact
        filter, 0.67): the restart is where the last such window before the lost one ended.

    n_ranges, span_s : the window of a range: the ranges (all anchors together) of the last
        ``span_s`` seconds, or the last ``n_ranges`` ranges where those span longer.

    window_s : [s] the span over which the hypotheses are compared.

    n_headings : headings of the bank, evenly spaced over 360°.

    fix_window_s : [s] the multilateration fix used lies this close to the restart.

    margin : [nats per range] a hypothesis replaces the run only when this much more likely.

    max_restarts : re-acquisitions made per run.

    max_episodes : episodes of lost lock examined per piece of the run.
    """

    z_lost: float = 3.0
    z_ok: float = 1.5
    n_ranges: int = 10
    span_s: float = 1.0
    window_s: float = 10.0
    n_headings: int = 12
    fix_window_s: float = 1.0
    margin: float = 0.2
    max_restarts: int = 3
    max_episodes: int = 5


def normalised_innovations(est: kf.Estimates, mask) -> tuple[np.ndarray, np.ndarray]:
    """Steps (R,) and normalised innovations ``|y| / √S`` (R,) of every range of a run, in time
    order (anchors of one step in column order); ``mask`` (T, M) the ranges present."""
    k, j = np.nonzero(np.asarray(mask))
    y = np.asarray(est.innovation)[k, j]
    S = np.asarray(est.innovation_var)[k, j]
    return k, np.abs(y) / np.sqrt(np.maximum(S, np.finfo(float).tiny))


def window_starts(t: np.ndarray, n: int, span_s: float) -> np.ndarray:
    """(R,) index of the first of the ranges at times ``t`` (R,) (sorted) in each one's window: the
    last ``span_s`` seconds, widened to the last ``n`` ranges where those span longer."""
    i = np.arange(t.shape[0])
    return np.minimum(np.maximum(i - n + 1, 0), np.searchsorted(t, t - span_s, side="right"))


def windowed_above(z: np.ndarray, lo: np.ndarray, c: float) -> np.ndarray:
    """(R,) bool: the lower median of ``z[lo[i] : i + 1]`` (its ``⌊(n − 1)/2⌋``-th smallest of ``n``)
    exceeds ``c`` — more than half of the window's values do (a cumulative count, O(R))."""
    above = np.concatenate([[0], np.cumsum(z > c)])
    i = np.arange(z.shape[0])
    return 2 * (above[i + 1] - above[lo]) > (i + 1 - lo)


def first_lost(
    est: kf.Estimates, mask, lock: LockParams, t, n_steps: int, after: int = 0
) -> tuple[int, int, int, float]:
    """The first episode of lost lock of a run (its steps ``[after, n_steps)``): the windows (see
    :class:`LockParams`) whose median ``|y|/√S`` exceeds ``lock.z_lost``.  Returns the step of the
    last range of its first window, the step where the last window before it with a median ≤
    ``lock.z_ok`` ended (``after`` if none), the step where the episode ends (the next window with
    a median ≤ ``lock.z_ok``, or ``n_steps``) and the first window's median; ``(-1, -1, -1, nan)``
    when lock holds.  ``t`` (T,) the run's step times [s]."""
    k, z = normalised_innovations(est, mask)
    keep = k < n_steps
    k, z = k[keep], z[keep]
    lo = window_starts(np.asarray(t, float)[k], lock.n_ranges, lock.span_s)
    full = np.arange(k.shape[0]) - lo + 1 >= lock.n_ranges
    lost = np.flatnonzero(windowed_above(z, lo, lock.z_lost) & full & (k >= after))
    if lost.size == 0:
        return -1, -1, -1, float("nan")
    i = int(lost[0])
    ok = ~windowed_above(z, lo, lock.z_ok) & full
    before = np.flatnonzero(ok[:i] & (k[:i] >= after))
    later = np.flatnonzero(ok[i:])
    end = int(k[i + later[0]]) if later.size else n_steps
    return int(k[i]), int(k[before[-1]]) if before.size else after, end, _lower_median(z[lo[i] : i + 1])


def _lower_median(z: np.ndarray) -> float:
    return float(np.sort(z)[(z.shape[0] - 1) // 2])


def mirror(p: np.ndarray, v: np.ndarray, anchors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position ``p`` (3,) and velocity ``v`` (3,) reflected in the plane that fits the anchors
    (M, 3) best (through their centroid, normal along their least principal axis): the other
    motion that near-coplanar anchors cannot tell apart from ``p`` by their ranges."""
    c = anchors.mean(axis=0)
    n = np.linalg.svd(anchors - c)[2][-1]
    return p - 2.0 * np.dot(p - c, n) * n, v - 2.0 * np.dot(v, n) * n


def turn_heading(q, psi):
    """Body → navigation quaternion(s) ``q`` (..., 4) turned about the navigation vertical by
    ``psi`` [rad]: ``q_z(ψ) ⊗ q``."""
    psi = jnp.asarray(psi, q.dtype)
    qz = jnp.stack([jnp.cos(psi / 2), jnp.zeros_like(psi), jnp.zeros_like(psi), jnp.sin(psi / 2)], -1)
    return rot.quat_mul(qz, q)


def fix_near(fixes, t: np.ndarray, k: int, window_s: float) -> Optional[tuple[np.ndarray, np.ndarray]]:
    """Position (3,) of the valid multilateration fix nearest step ``k`` within ``window_s`` and
    the velocity (3,) of a straight-line fit to the valid fixes within ``window_s`` of it (zero
    with fewer than 3); None without such a fix."""
    if fixes is None:
        return None
    valid = np.asarray(fixes.valid, bool)
    pos = np.asarray(fixes.position, float)
    t = t[: valid.shape[0]]  # the run's flight may be padded beyond the fixes
    if k >= t.shape[0]:
        return None
    near = np.flatnonzero(valid & (np.abs(t - t[k]) <= window_s))
    if near.size == 0:
        return None
    i = near[np.argmin(np.abs(t[near] - t[k]))]
    v = np.zeros(3)
    if near.size >= 3:
        A = np.column_stack([np.ones(near.size), t[near] - t[k]])
        coef, *_ = np.linalg.lstsq(A, pos[near], rcond=None)
        v = coef[1]
    return pos[i], v


def _bank_nll(model, params, flight: Flight, xs, P0):
    """(H,) robust innovation NLL of runs of ``flight`` from each prior ``xs`` (H, n), all with
    covariance ``P0``, and (H,) the number of ranges each saw (the same for all)."""

    def one(x):
        est = kf.run(model, params, flight, x, P0)
        return innovation_nll(est, flight.range_mask)

    return jax.vmap(one)(xs)


_bank = jax.jit(_bank_nll, static_argnums=0)


class Reacquirer:
    """The re-acquisition of one filter run, called by :func:`jaxnav.health.run_checked` after each
    healthy piece of the run (see the module docstring).

    Parameters
    ----------
    model, params, flight : the run's model, parameters and flight.
    make_state : ``(p (3,), v (3,), q (4,)) -> (x0, P0)``, the model's start from a position,
        velocity and attitude (the configuration's initial covariance and range offset).
    fixes : the flight's multilateration fixes (:class:`jaxnav.multilateration.Fixes`), or None.
    lock : :class:`LockParams` (None: the defaults).
    """

    def __init__(
        self,
        model,
        params,
        flight: Flight,
        make_state: Callable,
        fixes=None,
        lock: LockParams | None = None,
    ):
        self.model, self.params, self.flight = model, params, flight
        self.make_state, self.fixes, self.lock = make_state, fixes, LockParams() if lock is None else lock
        self.t = np.asarray(flight.t, float)
        self.restarts = 0
        self.mask = np.asarray(flight.range_mask)

    def __call__(self, est: kf.Estimates, start: int, n_valid: int, x_start=None):
        """A restart for the piece ``est`` of the run that starts at step ``start`` from the prior
        ``x_start`` and is real for ``n_valid`` steps.

        Returns ``(K, x_K, P_K, notes)``: the restart step ``K ≥ start`` (``K = start``: the piece
        again from a turned heading) and its prior, or ``K = -1`` when the run stays as it is;
        ``notes`` is one dict per episode of lost lock found (``step``, ``time_s``, ``problem``,
        ``restart``, ``changed``), the last one the restart's.  None when lock holds throughout.
        """
        lock = self.lock
        n = est.x.shape[0]
        mask = np.pad(self.mask[start : start + n_valid], ((0, n - n_valid), (0, 0)))
        t_piece = np.pad(self.t[start : start + n_valid], (0, n - n_valid), mode="edge")
        notes: list = []
        after = 0
        while len(notes) < lock.max_episodes:
            k, k_ok, end, z = first_lost(est, mask, lock, t_piece, n_valid, after)
            if k < 0:
                break
            K = start + max(1, k_ok)
            note = {
                "step": K,
                "time_s": float(self.t[K]),
                "problem": (
                    f"lost lock at t = {self.t[start + k]:.2f} s (median |innovation|/√S {z:.1f} > "
                    f"{lock.z_lost:g} over the last {lock.span_s:g} s)"
                ),
                "changed": False,
            }
            notes.append(note)
            if self.restarts >= lock.max_restarts:
                note["restart"] = f"not re-acquired: {self.restarts} re-acquisitions made already"
                break
            found = self._restart(est, start, n_valid, x_start, K, mask, note)
            if found is not None:
                self.restarts += 1
                note["changed"] = True
                return found[0], found[1], found[2], notes
            after = end
        return (-1, None, None, notes) if notes else None

    def _restart(self, est, start: int, n_valid: int, x_start, K: int, mask, note: dict):
        """The most likely restart of the piece ``est`` at step ``K`` (or again from its start):
        ``(K', x, P)``, or None when none beats the run by ``lock.margin``; says why in ``note``."""
        lock, t, model = self.lock, self.t, self.model
        W = max(2, int(round(lock.window_s / float(np.median(np.diff(t))))))
        sub = pad_slice(self.flight, K, bucket_length(W))  # few distinct lengths: few compilations
        sub = sub._replace(range_mask=_masked_after(sub.range_mask, W))
        n_r = int(np.asarray(sub.range_mask).sum())
        if n_r == 0:
            note["restart"] = f"not re-acquired: no range in the {lock.window_s:g} s after t = {t[K]:.2f} s"
            return None
        m = jnp.asarray(mask)
        upto = min(K - start + W, n_valid)
        as_run = _nll(est, m, K - start, upto)  # the run as it was, over the same window
        i = K - 1 - start
        q = model.attitude(est.x[i])
        starts = [
            ("the filter's own position", np.asarray(model.position(est.x[i])), np.asarray(model.velocity(est.x[i])))
        ]
        fx = fix_near(self.fixes, t, K, lock.fix_window_s)
        if fx is not None:
            starts.append(("the multilateration fix", fx[0], fx[1]))
        anchors = np.asarray(self.flight.anchors, float)
        starts += [(f"{label}, mirrored in the anchors' plane", *mirror(p, v, anchors)) for label, p, v in starts]
        psis = 2 * np.pi * np.arange(lock.n_headings) / lock.n_headings
        hyps = [(label, psi, self.make_state(p, v, turn_heading(q, psi))) for label, p, v in starts for psi in psis]
        P0 = hyps[0][2][1]
        n_max = 4 * lock.n_headings  # with a fix or without: one compiled bank (the first start repeated)
        xs = [h[2][0] for h in hyps]
        xs += xs[:1] * (n_max - len(xs))
        nll = np.asarray(_bank(model, self.params, sub, jnp.stack(xs), P0))[: len(hyps)]
        nll = np.where(np.isfinite(nll), nll, np.inf)
        b = int(np.argmin(nll))
        gain = (as_run - nll[b]) / n_r
        label, psi, (x_b, P_b) = hyps[b]
        if not gain > lock.margin:
            note["restart"] = (
                f"not re-acquired: the best of {len(hyps)} restarts ({label}, heading {_deg(psi)}) is "
                f"{gain:.2f} nats per range more likely than the run (≤ {lock.margin:g})"
            )
            return None
        if x_start is not None:
            # a heading wrong at K may have been wrong since the piece began: the piece again
            # from each heading, compared over the same steps with the run re-acquired at K
            L = bucket_length(upto)
            q0 = model.attitude(x_start)
            p0, v0 = np.asarray(model.position(x_start)), np.asarray(model.velocity(x_start))
            heads = [self.make_state(p0, v0, turn_heading(q0, a)) for a in psis]
            whole = pad_slice(self.flight, start, L)
            whole = whole._replace(range_mask=_masked_after(whole.range_mask, upto))
            nll0 = np.asarray(_bank(model, self.params, whole, jnp.stack([h[0] for h in heads]), heads[0][1]))
            nll0 = np.where(np.isfinite(nll0), nll0, np.inf)
            h = int(np.argmin(nll0))
            spliced = _nll(est, m, 0, K - start) + float(nll[b])
            if nll0[h] < spliced:
                note["step"], note["time_s"] = start, float(t[start])
                note["restart"] = (
                    f"re-started from t = {t[start]:.2f} s with the heading turned by {_deg(psis[h])} (the most "
                    f"likely of {len(psis)} headings, {(spliced - nll0[h]) / max(int(mask[:upto].sum()), 1):.2f} nats per range better "
                    f"than re-acquiring at t = {t[K]:.2f} s)"
                )
                return start, heads[h][0], heads[h][1]
        note["restart"] = (
            f"re-acquired at t = {t[K]:.2f} s from {label}, heading turned by {_deg(psi)} (the most likely of "
            f"{len(hyps)} restarts, {gain:.2f} nats per range better than the run over the next {lock.window_s:g} s)"
        )
        return K, x_b, P_b


def _masked_after(mask, n: int):
    """``mask`` (T, M) with the steps from ``n`` on masked out (on the host: no compiled program)."""
    m = np.asarray(mask).copy()
    m[n:] = False
    return jnp.asarray(m)


def _deg(psi: float) -> str:
    """A heading change [rad] as signed degrees in (−180, 180]."""
    d = np.degrees(psi) % 360.0
    return f"{(d - 360.0 if d > 180.0 else d):+.0f}°"


def _nll(est: kf.Estimates, mask, a: int, b: int) -> float:
    """Robust innovation NLL of the steps ``[a, b)`` of a run (``mask`` (T, M) its ranges)."""
    cut = est._replace(innovation_var=est.innovation_var[a:b], nis=est.nis[a:b])
    return float(innovation_nll(cut, mask[a:b]))
