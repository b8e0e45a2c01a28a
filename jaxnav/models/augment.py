"""Model combinators: extend any state model with extra states without copying it.

:func:`with_range_bias` appends one constant (or slowly wandering) range bias per range column,
``r_j = h_j(x) + b_j``: the per-anchor antenna-delay / anchor-reference offsets that real UWB
systems show (−0.4 … 0 m on the Crazyflie flights), estimated online from the data.
:func:`with_range_gm` appends a first-order Gauss–Markov range error per column,
:func:`with_latency` constant range / height-sensor delay states, and
:func:`with_height_noise_growth` a height noise that grows with the reading.  All but the last
are one private builder, :func:`_append_states` (B linear scalar states composed
block-diagonally with the base's F, G, Q, reset, injection and structured ``predict_cov``).
What each does to a sensor's prediction is a :class:`~jaxnav.models.base.Term` of the model: the
sensors (:mod:`jaxnav.measurements`) know nothing of them.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from jaxnav.models.base import FilterParams, Model, Structure, Term


def with_range_bias(
    model: Model, n_cols: int, shared: bool = False, name: str | None = None, common_only: bool = False
) -> Model:
    """``model`` with range-bias states appended to the state and to the error state.

    ``shared=False``: one bias per range column, ``r_j = h_j(x) + b_j``, initial 1-σ
    ``params.range_bias0``.  ``common_only=True``: one bias shared by every column,
    ``r_j = h_j(x) + b_0`` (the antenna delay alone; per-anchor offsets are then left to the noise).  ``shared=True``: a common bias (antenna delay, shared by all anchors)
    plus per-column deviations, ``r_j = h_j(x) + b_0 + b_j``, with initial 1-σ ``range_bias0`` for
    b_0 and ``range_bias_dev`` for the b_j — independent per-anchor biases are only weakly
    observable from a metre of motion, a common one is observable from any motion.
    All biases follow ``b_{k+1} = b_k + w_k``, ``Var(w_k) = Δt·range_bias_rw²``.  F, G, H gain
    identity / zero blocks, and the noise vector gains one entry per bias state.
    """
    S = 1 if shared else 0
    B = 1 if common_only else n_cols + S

    def sel(col, dtype):
        """Which bias states a range of column ``col`` sees: (B,) of 0/1."""
        if common_only:
            return jnp.ones(1, dtype)
        s = (jnp.arange(B) == col + S).astype(dtype)
        return s.at[0].set(1.0) if shared else s

    n, ne = model.dim, model.n_err

    def bias(x, aux, h, H):
        s = sel(aux[2], x.dtype)
        return h + s @ x[n : n + B], H.at[..., ne : ne + B].add(s)

    def q(dt, dtype, params):
        return jnp.broadcast_to(jnp.asarray(params.range_bias_rw, dtype) ** 2 * dt, (B,))

    def sd(params, dtype):
        s = jnp.broadcast_to(jnp.asarray(params.range_bias0, dtype), (B,))
        if shared and not common_only:
            s = jnp.concatenate([s[:1], jnp.broadcast_to(jnp.asarray(params.range_bias_dev, dtype), (n_cols,))])
        return s

    blocks: tuple[tuple[str, int, int], ...]
    if common_only:
        blocks = (("range_bias_common", ne, ne + 1),)
    elif shared:
        blocks = (("range_bias_shared", ne, ne + 1), ("range_bias", ne + 1, ne + B))
    else:
        blocks = (("range_bias", ne, ne + B),)
    tag = "common_" if common_only else ("shared_" if shared else "")
    return _append_states(
        model,
        B,
        phi=lambda dt, dtype: jnp.ones((), dtype),
        q=q,
        mean=np.zeros(B),
        sd=sd,
        name=name or f"{model.name}+{tag}bias",
        blocks=blocks,
        noise_name="w_rb",
        terms=(Term("range", bias),),
    )


def _mm(A, B):
    """``A @ B`` as a multiply-reduce (fused into a loop kernel, unlike a dot)."""
    return jnp.sum(A[:, :, None] * B[None, :, :], axis=1)


def _append_states(
    model: Model,
    B: int,
    phi,
    q,
    mean,
    sd,
    name: str,
    blocks: tuple,
    noise_name: str,
    terms: tuple = (),
) -> Model:
    """``model`` with B additive scalar states appended, each a first-order linear process
    ``s_{k+1} = φ s_k + w_k`` (``phi(dt, dtype)`` → scalar or (B,); ``Var(w) = q(dt, dtype, params)``
    (B,)), initial mean ``mean`` and 1-σ ``sd`` (B,), or ``sd(params, dtype)``.  ``terms`` are the
    new states' parts of sensor predictions (:class:`~jaxnav.models.base.Term`), appended to the
    base's; a sensor sees the new states only through them.  F, G, reset and the structured
    ``predict_cov`` hook are composed block-diagonally with the base's."""
    n, ne, m = model.dim, model.n_err, model.noise_dim

    def transition(x, u, dt, params):
        return jnp.concatenate([model.transition(x[:n], u, dt, params), phi(dt, x.dtype) * x[n:]])

    def transition_noise(x, u, w, dt, params):
        return jnp.concatenate([model.transition_noise(x[:n], u, w[:m], dt, params), phi(dt, x.dtype) * x[n:] + w[m:]])

    def jacobians(x, u, dt, params):
        F0, G0 = model.jacobians(x[:n], u, dt, params)
        Fb = jnp.broadcast_to(phi(dt, x.dtype), (B,)) * jnp.eye(B, dtype=x.dtype)
        F = jnp.zeros((ne + B, ne + B), x.dtype).at[:ne, :ne].set(F0).at[ne:, ne:].set(Fb)
        G = jnp.zeros((ne + B, m + B), x.dtype).at[:ne, :m].set(G0).at[ne:, m:].set(jnp.eye(B, dtype=x.dtype))
        return F, G

    def process_cov(params: FilterParams, dt):
        Q0 = model.process_cov(params, dt)
        return jnp.zeros((m + B, m + B), Q0.dtype).at[:m, :m].set(Q0).at[m:, m:].set(jnp.diag(q(dt, Q0.dtype, params)))

    def nav_jac(x):
        pad = jnp.zeros((B,), x.dtype)
        return tuple(
            jnp.concatenate([J, jnp.broadcast_to(pad, J.shape[:-1] + (B,))], axis=-1) for J in model.nav_jac(x[:n])
        )

    def inject(x, P):
        xb, P0 = model.inject(x[:n], P[:ne, :ne])
        J = model.inject_jac(x[:n])
        # the cross blocks as multiply-reduces: a dot would keep XLA from compiling a single run's
        # step loop into one kernel (``products`` of jaxnav.filter.run)
        top, left = _mm(J, P[:ne, ne:]), _mm(P[ne:, :ne], J.T)
        P = P.at[:ne, :ne].set(P0).at[:ne, ne:].set(top).at[ne:, :ne].set(left)
        return jnp.concatenate([xb, x[n:]]), P

    def inject_jac(x):
        return jnp.eye(ne + B, dtype=x.dtype).at[:ne, :ne].set(model.inject_jac(x[:n]))

    def init(params: FilterParams, p0, v0, q0):
        x0, P0 = model.init(params, p0, v0, q0)
        sd0 = sd(params, x0.dtype) if callable(sd) else jnp.asarray(sd, x0.dtype)
        P = jnp.zeros((ne + B, ne + B), x0.dtype).at[:ne, :ne].set(P0).at[ne:, ne:].set(jnp.diag(sd0**2))
        return jnp.concatenate([x0, jnp.asarray(mean, x0.dtype)]), P

    plus = minus = reset = None
    if model.boxplus is not None:

        def plus(x, dx):
            return jnp.concatenate([model.plus(x[:n], dx[:ne]), x[n:] + dx[ne:]])

        def minus(x1, x0):
            return jnp.concatenate([model.minus(x1[:n], x0[:n]), x1[n:] - x0[n:]])

    if model.reset_jac is not None:

        def reset(x, dx):
            return jnp.eye(ne + B, dtype=x.dtype).at[:ne, :ne].set(model.reset_jac(x[:n], dx[:ne]))

    structure, base = None, model.structured()
    if base is not None:

        def pcov(x, u, dt, params, P, C=None):
            """The base's structured ``predict_cov`` with the new states: F = blockdiag(F₀, φ),
            G Q Gᵀ = blockdiag(G₀ Q₀ G₀ᵀ, q), (P symmetric)."""
            f = jnp.broadcast_to(phi(dt, P.dtype), (B,))
            Cx = P[:ne, ne:] if C is None else jnp.concatenate([P[:ne, ne:], C[:ne]], axis=1)
            P0, FC = base.predict_cov(x[:n], u, dt, params, P[:ne, :ne], Cx)
            Fb = FC[:, :B] * f[None, :]
            P1 = jnp.block([[P0, Fb], [Fb.T, f[:, None] * P[ne:, ne:] * f[None, :] + jnp.diag(q(dt, P.dtype, params))]])
            return P1, None if C is None else jnp.concatenate([FC[:, B:], f[:, None] * C[ne:]])

        factors = None
        if base.factors is not None:
            base_factors = base.factors

            def factors(x, u, dt, params):
                """The base's prediction factors with the new states: Φ's coupled rows gain zero
                columns, its diagonal rows the new states' φ, and G Q Gᵀ their q (the form of
                :func:`~jaxnav.models.base.predict_split`, so a single run keeps its fused products)."""
                top0, phi0, gqg0 = base_factors(x[:n], u, dt, params)
                dtype = top0.dtype
                top = jnp.concatenate([top0, jnp.zeros((top0.shape[0], B), dtype)], axis=1)
                f = jnp.broadcast_to(phi(dt, dtype), (B,))
                gqg = jnp.zeros((ne + B, ne + B), dtype).at[:ne, :ne].set(gqg0)
                return top, jnp.concatenate([phi0, f]), gqg.at[ne:, ne:].set(jnp.diag(q(dt, dtype, params)))

        # the base's reset_block stays valid (J = I on the new states); its reduced block does not
        # describe the new states
        structure = Structure((n + B, ne + B), pcov, reset_block=base.reset_block, factors=factors)

    return model._replace(
        name=name,
        dim=n + B,
        noise_dim=m + B,
        blocks=model.blocks + blocks,
        noise_blocks=model.noise_blocks + ((noise_name, m, m + B),),
        transition=transition,
        transition_noise=transition_noise,
        jacobians=jacobians,
        process_cov=process_cov,
        inject=inject,
        inject_jac=inject_jac,
        init=init,
        position=lambda x: model.position(x[:n]),
        velocity=lambda x: model.velocity(x[:n]),
        attitude=lambda x: model.attitude(x[:n]),
        nav_jac=nav_jac,
        err_dim=-1 if model.err_dim < 0 else ne + B,
        boxplus=plus,
        boxminus=minus,
        reset_jac=reset,
        terms=model.terms + tuple(terms),
        structure=structure,
    )


def with_latency(
    model: Model,
    ranges: tuple | None = (0.0, 0.1),
    height: tuple | None = None,
    rw: float = 0.0,
    name: str | None = None,
) -> Model:
    """``model`` with constant sensor-delay states [s] appended: ``d_r`` (every range column) and/or
    ``d_h`` (the height sensor); ``ranges`` / ``height`` are ``(prior mean, prior 1-σ)`` or None.

    A reading stamped at ``t`` was taken at ``t − d``; to first order in ``d``::

        r(t) = ‖p(t − d_r) + C ℓ − a‖ ≈ h_r(x) − d_r · ûᵀ v,   û = (p − a)/‖p − a‖
        z(t) = h_z(x(t − d_h))        ≈ h_z(x) − d_h · v_z

    (``û`` leaves out the lever arm — a few cm against metres of range — so the Jacobian stays exact
    for the model as written.)  ``H`` gains ``−d_r (I − ûûᵀ) v/‖p − a‖`` on p, ``−d_r û`` on v
    (through the model's ``nav_jac``) and ``−ûᵀv`` on ``d_r`` (height: ``−d_h`` on v_z, ``−v_z`` on
    ``d_h``).  The delays are random
    constants (``rw`` [s/√s] lets them wander); F is the identity on them.
    """
    n, ne = model.dim, model.n_err
    use_r, use_h = ranges is not None, height is not None
    B = int(use_r) + int(use_h)
    if B == 0:
        return model
    ir, ih = 0, int(use_r)  # offsets of d_r, d_h among the appended states
    priors = [p for p in (ranges if use_r else None, height if use_h else None) if p is not None]

    def delayed_range(x, aux, h, H):
        d = model.position(x[:n]) - aux[0]
        r2 = jnp.sum(d * d)
        r = jnp.sqrt(jnp.where(r2 > 0, r2, 1.0))
        u_los = jnp.where(r2 > 0, d / r, 0.0)
        v, lag = model.velocity(x[:n]), x[n + ir]
        Jp, Jv, _ = model.nav_jac(x[:n])
        dH = -lag * jnp.sum(((v - u_los * (u_los @ v)) / r)[:, None] * Jp + u_los[:, None] * Jv, axis=0)
        return h - lag * (u_los @ v), H.at[..., :ne].add(dH).at[..., ne + ir].set(-(u_los @ v))

    def delayed_height(x, aux, h, H):
        vz, lag = model.velocity(x[:n])[2], x[n + ih]
        dH = -lag * model.nav_jac(x[:n])[1][2]
        return h - lag * vz, H.at[..., :ne].add(dH).at[..., ne + ih].set(-vz)

    terms = ((Term("range", delayed_range),) if use_r else ()) + ((Term("height", delayed_height),) if use_h else ())
    blocks = ((("latency_r", ne + ir, ne + ir + 1),) if use_r else ()) + (
        (("latency_h", ne + ih, ne + ih + 1),) if use_h else ()
    )
    return _append_states(
        model,
        B,
        phi=lambda dt, dtype: jnp.ones((), dtype),
        q=lambda dt, dtype, params: jnp.full(B, rw * rw * dt, dtype),
        mean=[float(p[0]) for p in priors],
        sd=[float(p[1]) for p in priors],
        name=name or f"{model.name}+latency",
        blocks=blocks,
        noise_name="w_lat",
        terms=terms,
    )


def with_height_noise_growth(model: Model, length: float, name: str | None = None) -> Model:
    """A height sensor whose noise grows with the distance it reads, ``σ(z) = σ_h (1 + z/L)``
    (a time-of-flight ranger: fewer photons back from farther), through the variance-stabilising
    transform ``φ(z) = L log(1 + z/L)`` (``φ' = 1/(1 + z/L)``, so ``φ(z_meas)`` has the constant
    1-σ ``σ_h`` to first order): a :class:`~jaxnav.models.base.Term` maps the height prediction
    to ``φ(h(x))`` and its Jacobian to ``φ'(h(x)) H``.  The flight's heights must be given as
    ``φ(z)`` too (:func:`jaxnav.measurements.height_transform`); the engine and its χ² gate are unchanged.
    """
    from jaxnav.measurements import height_transform

    if not length or length == float("inf"):
        return model

    def grow(x, aux, h, H):
        return height_transform(h, length), H / (1.0 + jnp.maximum(h, 0.0) / length)[..., None]

    return model._replace(name=name or f"{model.name}+hgrow", terms=model.terms + (Term("height", grow),))


def with_range_gm(model: Model, sigma, tau: float, name: str | None = None) -> Model:
    """``model`` with a first-order Gauss–Markov range error per range column appended:
    ``r_j = h_j(x) + e_j``, ``e_{k+1} = φ e_k + w_k``, ``φ = exp(−Δt/τ)``, ``Var(w_k) = σ_j²(1 − φ²)``
    (stationary 1-σ ``σ_j``, correlation time ``τ`` [s]; the initial 1-σ is ``σ_j`` too) — the
    time-correlated part of the UWB error (multipath that changes as the tag moves) that a white R
    would count as independent at every range.  ``sigma`` (M,) [m] is static (a column with
    ``σ_j = 0`` keeps a state that stays at zero)."""

    sig = np.asarray(sigma, float)
    n, ne, B = model.dim, model.n_err, int(sig.shape[0])

    def phi(dt, dtype):
        return jnp.exp(-jnp.asarray(dt, dtype) / tau)

    def gm(x, aux, h, H):
        s = (jnp.arange(B) == aux[2]).astype(x.dtype)
        return h + s @ x[n : n + B], H.at[..., ne : ne + B].add(s)

    return _append_states(
        model,
        B,
        phi=phi,
        q=lambda dt, dtype, params: jnp.asarray(sig**2, dtype) * (1.0 - phi(dt, dtype) ** 2),
        mean=np.zeros(B),
        sd=sig,
        name=name or f"{model.name}+gm",
        blocks=(("range_gm", ne, ne + B),),
        noise_name="w_gm",
        terms=(Term("range", gm),),
    )
