"""The paper's Biggs verification case against an independent scipy integration.

The reference equations are written out here from the textbook model (a
sprung mass on a massless wheel following the beam, Yang & Yau 1997 §2), not
taken from the library: body bounce ``y`` from static equilibrium, beam modes
``q_i`` with ``φ_i = sin(iπx/L)``, contact load ``P − k(y − z)``.
"""

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import vbi_jax as vj

MV, KV, G = 5.75e3, 1.595e6, 9.81
L, E, I, MU = 25.0, 2.87e9, 2.9, 2303.0


def reference(v, n, t_eval):
    kappa = np.arange(1, n + 1) * np.pi / L
    N = MU * L / 2
    S = E * I * kappa**4 * L / 2

    def rhs(t, s):
        y, yd, q, qd = s[0], s[1], s[2:2 + n], s[2 + n:]
        x = v * t
        on = 0.0 <= x <= L
        phi = np.sin(kappa * x) if on else np.zeros(n)
        z = phi @ q
        spring = KV * (y - z)  # undamped: the wheel velocity does not enter
        ydd = -spring / MV
        qdd = (-S * q - phi * (MV * G - spring)) / N
        return np.concatenate([[yd, ydd], qd, qdd])

    t_exit = L / v
    s0 = np.zeros(2 + 2 * n)
    # Integrate on and off the span separately so the kink at exit is a segment boundary.
    opts = dict(method="DOP853", rtol=1e-11, atol=1e-14, dense_output=True)
    on_span = solve_ivp(rhs, (0.0, t_exit), s0, **opts)
    off_span = solve_ivp(rhs, (t_exit, t_eval[-1]), on_span.y[:, -1], **opts)
    first = t_eval <= t_exit
    y = np.concatenate([on_span.sol(t_eval[first]), off_span.sol(t_eval[~first])], axis=1)
    body, q = y[0], y[2:2 + n]
    midspan = np.sin(kappa * L / 2) @ q
    return body, midspan


def test_biggs_case_matches_independent_scipy_integration():
    v = 100 / 3.6
    n = 5
    traj = vj.simulate(vj.biggs_vehicle(), vj.biggs_bridge(), speed=v, run=vj.Run(dt=1e-4, duration=1.4, n_modes=n))
    t = np.asarray(traj.t)
    body, midspan = reference(v, n, t)
    # RK4 at dt = 1e-4 on a problem whose fastest mode is ω5 ≈ 750 rad/s: ω·dt = 0.075, global error
    # ~ (ω dt)^4/120 relative on that (small) mode; the kink at exit costs O(dt²) once.  Measured:
    # 7e-9 (midspan) and 5e-12 (body) of the peaks; tolerance 1e-7 keeps a margin of ~15 while any
    # modelling difference (a missing term, a wrong sign) shows at the percent level.
    scale_w = np.max(np.abs(midspan))
    scale_y = np.max(np.abs(body))
    assert np.max(np.abs(np.asarray(traj.midspan) - midspan)) <= 1e-7 * scale_w
    assert np.max(np.abs(np.asarray(traj.body_disp) - body)) <= 1e-7 * scale_y
    # Sanity: the vehicle is heavier than a moving force of its weight is light: the dynamic
    # midspan deflection is in the range reported for this benchmark (a few mm).
    assert 1e-3 < scale_w < 1e-2


def test_rk4_is_fourth_order():
    # Smooth window: stop before the axle leaves the span (the exit is a kink).
    v = 100 / 3.6
    n = 3
    t_end = 0.6
    ref = vj.simulate(vj.biggs_vehicle(), vj.biggs_bridge(), speed=v, run=vj.Run(dt=t_end / 19200, duration=t_end, n_modes=n))
    steps = np.array([150, 300, 600, 1200])
    errors = []
    for ns in steps:
        traj = vj.simulate(vj.biggs_vehicle(), vj.biggs_bridge(), speed=v, run=vj.Run(dt=t_end / ns, duration=t_end, n_modes=n))
        # Compare every sample of the coarse grid with the same instant on the reference grid.
        stride = 19200 // ns
        errors.append(np.max(np.abs(np.asarray(traj.body_disp) - np.asarray(ref.body_disp)[::stride])))
    slope = np.polyfit(np.log(t_end / steps), np.log(errors), 1)[0]
    assert slope == pytest.approx(4.0, abs=0.5), (slope, errors)
