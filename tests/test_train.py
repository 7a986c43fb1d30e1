"""Full cars and trains: published car data, statics, rigid-secondary limit, train resonance and
cancellation (Yang, Yau & Hsu 1997), gradients, and the sweep on trains."""

import importlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import vbi_jax as vj
from vbi_jax import assembly
simulate_module = importlib.import_module("vbi_jax.simulate")

CAR_SPEED = 250 / 3.6


def beam_with_frequency(L, f1, zeta=0.0, mu=1.0e4):
    """A span of length ``L`` [m] whose first frequency is ``f1`` [Hz]."""
    EI = (2 * np.pi * f1) ** 2 * mu * (L / np.pi) ** 4
    return vj.Bridge(L=L, E=EI, I=1.0, mu=mu, zeta=zeta)


def test_zeng2014_cars_have_their_published_frequencies():
    # Zeng et al. (2014) Table 1 prints, to two decimals, the car-body bounce and pitch and the bogie
    # bounce and pitch frequencies.  This model on rigid track (wheels fixed) has the same numbers:
    # tolerance 0.006 Hz = half the printed resolution plus the weak bounce–pitch coupling.
    f = np.sort(assembly.rigid_track_frequencies(vj.zeng2014_trailer_car().assemble())[0])
    assert f[[0, 1, 2, 4]] == pytest.approx([0.75, 0.84, 6.00, 7.10], abs=0.006)
    # The motor car's car-body pair matches; its bogie pair (printed 4.78 bounce, 6.28 pitch) is this
    # model's pitch (2 k1 l_t² / I_t) and bounce ((2 k1 + k2) / M_t): the same two numbers, swapped rows.
    car = vj.zeng2014_motor_car()
    f = np.sort(assembly.rigid_track_frequencies(car.assemble())[0])
    assert f[[0, 1]] == pytest.approx([0.84, 0.97], abs=0.006)
    lt = car.half_wheelbase
    assert np.sqrt(2 * car.k1 * lt**2 / car.bogie_inertia) / (2 * np.pi) == pytest.approx(4.78, abs=0.006)
    # (uncoupled estimate 6.27 Hz; the coupled eigenvalue, checked next, is 6.28)
    assert np.sqrt((2 * car.k1 + car.k2) / car.bogie_mass) / (2 * np.pi) == pytest.approx(6.28, abs=0.02)
    assert f[[2, 4]] == pytest.approx([4.78, 6.28], abs=0.006)


def test_bridge_preset_has_its_published_frequencies():
    f = np.asarray(vj.natural_frequencies(vj.zeng2014_bridge(), 2)) / (2 * np.pi)
    assert f == pytest.approx([5.72, 22.89], abs=0.015)


def mixed_train(n=3, actuation="primary"):
    kinds = [vj.zeng2014_motor_car(actuation), vj.zeng2014_trailer_car(actuation)]
    return vj.train([kinds[i % 2] for i in range(n)], spacing=vj.ZENG2014_CAR_LENGTH)


def test_static_axle_loads_carry_the_train_weight():
    tr = mixed_train(3)
    weight = sum(float(c.body_mass + 2 * c.bogie_mass + 4 * c.wheel_mass) for c in
                 (tr.vehicle(i) for i in range(3))) * 9.81
    P = np.asarray(tr.assemble().static_loads)
    assert P.sum() == pytest.approx(weight, rel=1e-12)
    # a symmetric car shares its weight equally between its four wheelsets
    car = vj.zeng2014_trailer_car()
    assert np.asarray(car.static_axle_loads()) == pytest.approx(
        np.full(4, (car.body_mass / 4 + car.bogie_mass / 2 + car.wheel_mass) * 9.81), rel=1e-12)


@pytest.mark.parametrize("actuation", ["primary", "secondary"])
def test_contact_forces_balance_the_weight_and_the_inertia(actuation):
    # On rigid track (the approach) the train stays at rest and the contact forces are its weight at
    # every instant; on the span, Newton for the whole train: Σ R_j − W = Σ M_i r̈_i (bounce DOFs) +
    # Σ Mw_j z̈_j, every internal (secondary, actuator) force cancelling.  Rounding only: 1e-9 of W.
    tr = mixed_train(2, actuation)
    traj = vj.simulate(tr, vj.zeng2014_bridge(0.01), vj.PID(2e4, 0.0, 5e3), speed=CAR_SPEED, run=vj.Run(approach=20.0, duration=1.5, dt=2e-4))
    asm = tr.assemble()
    cars = [tr.vehicle(i) for i in range(tr.n_vehicles)]
    W = 9.81 * sum(float(c.body_mass + 2 * c.bogie_mass + 4 * c.wheel_mass) for c in cars)   # from the data
    R = np.asarray(traj.contact_force).sum(axis=1)
    rigid = np.asarray(traj.t) < 20.0 / CAR_SPEED          # every axle still on the approach
    assert (np.asarray(traj.on_span)[rigid] == 0).all() and rigid.sum() > 100
    assert np.abs(R[rigid] - W).max() < 1e-9 * W
    assert np.abs(np.asarray(traj.vehicle_disp)[rigid[:, None].repeat(traj.vehicle_disp.shape[1], 1)]).max() < 1e-12
    mass = np.asarray(asm.mass)                       # (V, 6), bounce DOFs at 0, 2, 4
    acc = np.asarray(traj.vehicle_acc).reshape(-1, 2, 6)
    inertia = np.einsum("tvi,vi->t", acc[:, :, [0, 2, 4]], mass[:, [0, 2, 4]])
    wheels = np.asarray(traj.wheel_acc) @ np.asarray(asm.wheel_mass).ravel()
    assert np.abs(R - W - inertia - wheels).max() < 1e-9 * W
    assert np.abs(inertia).max() > 1e-4 * W   # the check is not of zeros


def test_rigid_secondary_car_is_two_bogies_carrying_the_car():
    # A car whose secondary is rigid moves its bogie centres with the car body; with I_c = M_c l_c² the
    # car body is two point masses M_c/2 over the bogie centres, so the car is two bogies (half cars of
    # body mass M_t + M_c/2, pitch inertia I_t) 2 l_c apart.  The stiff secondary's deviation is
    # O(ω_vehicle² / ω_secondary²): ~2e-4 of the bogie bounce at k2 = 1e10 N/m, falling 10× per decade.
    c0 = vj.zeng2014_trailer_car()
    lc, lt = c0.bogie_half_distance, c0.half_wheelbase
    bridge = vj.zeng2014_bridge(0.01)

    def car(k2):
        return vj.Car(body_mass=c0.body_mass, body_inertia=c0.body_mass * lc**2, bogie_mass=c0.bogie_mass,
                      bogie_inertia=c0.bogie_inertia, wheel_mass=c0.wheel_mass, bogie_half_distance=lc,
                      half_wheelbase=lt, k1=c0.k1, c1=c0.c1, k2=k2, c2=0.0)

    bogie = vj.half_car(c0.bogie_mass + c0.body_mass / 2, c0.bogie_inertia, lt, lt, k=c0.k1, c=c0.c1,
                        wheel_mass=c0.wheel_mass)
    run = dict(speed=CAR_SPEED, run=vj.Run(duration=1.2, dt=1e-4))
    pair = vj.simulate(vj.train([bogie, bogie], spacing=2 * lc), bridge, **run)
    ref = np.asarray(pair.vehicle_disp)          # (z1, θ1, z2, θ2)
    scale = np.abs(ref).max(axis=0)
    errors = []
    for k2 in (1e9, 1e10):
        traj = vj.simulate(car(k2), bridge, **run)
        bogies = np.asarray(traj.vehicle_disp)[:, 2:]
        errors.append(np.abs(bogies - ref).max(axis=0) / scale)
        if k2 == 1e10:
            assert errors[-1].max() < 5e-4
            assert np.abs(np.asarray(traj.midspan - pair.midspan)).max() < 1e-5 * np.abs(np.asarray(pair.midspan)).max()
            # car body bounce = mean of the bogie centres, pitch = their difference over 2 l_c
            zc = np.asarray(traj.body_disp)
            assert np.abs(zc - 0.5 * (ref[:, 0] + ref[:, 2])).max() < 5e-4 * scale[0]
            # the contact forces converge more slowly: the stiff secondary's own mode (~330 Hz) rings after
            # each axle's entry kink; 1 % of their dynamic range
            P = np.asarray(pair.contact_force) - np.asarray(vj.train([bogie, bogie], spacing=2 * lc)
                                                                 .assemble().static_loads).ravel()
            assert np.abs(np.asarray(traj.contact_force - pair.contact_force)).max() < 1e-2 * np.abs(P).max()
    ratio = errors[0][[0, 2]] / errors[1][[0, 2]]
    assert np.all((ratio > 7) & (ratio < 13))   # first order in 1/k2


def test_train_of_one_vehicle_is_that_vehicle():
    bogie, bridge = vj.paper_bogie(), vj.paper_bridge()
    a = vj.simulate(bogie, bridge, vj.paper_pid(), speed=300 / 3.6, run=vj.Run(duration=1.0))
    b = vj.simulate(vj.train([bogie], spacing=1.0), bridge, vj.paper_pid(), speed=300 / 3.6, run=vj.Run(duration=1.0))
    for name in ("body_acc", "body_disp", "midspan", "force", "contact_force"):
        assert np.abs(np.asarray(getattr(a, name)) - np.asarray(getattr(b, name))).max() <= 1e-12 * max(
            1.0, float(np.abs(np.asarray(getattr(a, name))).max()))


def test_force_train_is_one_vehicle_with_all_its_axles():
    bridge = beam_with_frequency(20.0, 4.0, zeta=0.01)
    D, n = 20.0, 6
    a = vj.simulate(vj.force_train(1e5, n, D), bridge, speed=60.0, run=vj.Run(dt=5e-4, n_modes=3))
    b = vj.simulate(vj.moving_force(1e5, -D * np.arange(n)), bridge, speed=60.0, run=vj.Run(dt=5e-4, n_modes=3))
    assert np.abs(np.asarray(a.midspan - b.midspan)).max() < 1e-12 * np.abs(np.asarray(b.midspan)).max()


def test_force_train_resonates_at_f1_D_over_i():
    # A train of N = 12 equal forces at spacing D on a span with f1 = 4 Hz, L = D (no cancellation):
    # the peak midspan deflection against speed peaks at v = f1·D/i (Yang, Yau & Hsu 1997), here on
    # a 1 % speed grid; the peak stands far above the response away from it.
    f1, D = 4.0, 20.0
    bridge = beam_with_frequency(D, f1, zeta=0.005)
    tr = vj.force_train(1e5, 12, D)
    for i in (1, 2):
        v_res = f1 * D / i
        speeds = v_res * np.linspace(0.9, 1.1, 21)
        res = vj.sweep(tr, bridge, vj.Passive(), speeds, run=vj.Run(dt=5e-4, n_modes=2), progress=False)
        k = int(np.argmax(res.max_midspan))
        assert speeds[k] / v_res - 1 == pytest.approx(0.0, abs=0.011)
        assert res.max_midspan[k] > 2.0 * max(res.max_midspan[0], res.max_midspan[-1])


def test_force_train_cancellation_at_L_over_D_one_and_a_half():
    # Each force leaves the span with free vibration ∝ |cos(π f1 L / v)|: at the first resonance
    # v = f1·D and L/D = 1.5 it is zero, so the train leaves the (undamped, one-mode) span at rest;
    # at L/D = 1 it is the largest.  Residual / peak: below 1e-8 (RK4 at dt = 2.5e-4) against ~1.
    f1, D = 4.0, 20.0
    tr = vj.force_train(1e5, 12, D)
    residual = {}
    for ratio in (1.0, 1.5):
        L = ratio * D
        traj = vj.simulate(tr, beam_with_frequency(L, f1), speed=f1 * D, run=vj.Run(dt=2.5e-4, n_modes=1))
        after = np.asarray(traj.t) > (L + tr.spread) / (f1 * D) + 1e-3
        w = np.abs(np.asarray(traj.midspan))
        residual[ratio] = w[after].max() / w.max()
    assert residual[1.5] < 1e-8
    assert residual[1.0] > 0.9


def two_car_rms(k2, kp, E):
    cars = [vj.zeng2014_motor_car(), vj.zeng2014_trailer_car()]
    cars[1] = vj.Car(**{**cars[1].__dict__, "k2": k2})
    tr = vj.train(cars, spacing=vj.ZENG2014_CAR_LENGTH)
    b = vj.zeng2014_bridge(0.01)
    bridge = vj.Bridge(L=b.L, E=E, I=b.I, mu=b.mu, zeta=b.zeta)
    traj = vj.simulate(tr, bridge, vj.PID(kp, 1.0e4, 5.0e3), speed=CAR_SPEED, run=vj.Run(duration=0.8, dt=2e-4))
    return jnp.sqrt(jnp.mean(traj.car_acc**2))


def test_gradients_through_a_two_car_train_match_finite_differences():
    # a car's secondary stiffness, the controller's gain and the span's modulus; not the speed: the
    # axles' entry instants move with it against the fixed step, which makes J(v) piecewise smooth
    # (the same holds for the single bogie)
    x0 = (6.0e5, 2.0e4, 3.45e10)
    grads = jax.grad(two_car_rms, argnums=(0, 1, 2))(*x0)
    for i, g in enumerate(grads):
        h = 1e-4 * x0[i]
        up = list(x0)
        dn = list(x0)
        up[i] += h
        dn[i] -= h
        fd = float(two_car_rms(*up) - two_car_rms(*dn)) / (2 * h)
        # step 1e-4 relative: truncation ~1e-8, round-off ~1e-12 relative
        assert float(g) == pytest.approx(fd, rel=1e-5), i
        assert abs(float(g)) > 0


def test_sweep_over_a_train_equals_simulate():
    tr = mixed_train(2)
    bridge = vj.zeng2014_bridge(0.01)
    speeds = np.array([200.0, 280.0]) / 3.6
    res = vj.sweep(tr, bridge, vj.paper_pid(), speeds, run=vj.Run(dt=2e-4, n_modes=4, window="crossing"), progress=False)
    assert res.max_car_acc.shape == (2, 2) and res.max_force.shape == (2, 8)
    for i, v in enumerate(speeds):
        traj = vj.simulate(tr, bridge, vj.paper_pid(), speed=v, run=vj.Run(dt=2e-4, n_modes=4))
        w = vj.crossing_window(tr, bridge, v)
        sel = (np.asarray(traj.t) >= w[0]) & (np.asarray(traj.t) <= w[1])
        car = np.asarray(traj.car_acc)[sel]
        assert res.max_car_acc[i] == pytest.approx(np.abs(car).max(axis=0), rel=1e-9)
        assert res.rms_car_acc[i] == pytest.approx(np.sqrt((car**2).mean(axis=0)), rel=1e-9)
        wk = np.asarray(vj.comfort.weight(traj.car_acc, 2e-4, "Wk"))[sel]
        assert res.rms_car_acc_wk[i] == pytest.approx(np.sqrt((wk**2).mean(axis=0)), rel=1e-8)
        deck = np.abs(np.asarray(traj.deck_acceleration(np.asarray(vj.metrics.DECK_POINTS) * bridge.L)))[sel]
        assert res.max_deck_acc[i] == pytest.approx(deck.max(), rel=1e-9)
        assert res.max_body_acc[i] == pytest.approx(res.max_car_acc[i][0], rel=1e-12)
    # the histories path computes the same per-car and deck metrics from the full trajectories
    hist = vj.sweep(tr, bridge, vj.paper_pid(), speeds, run=vj.Run(dt=2e-4, n_modes=4, window="crossing"), histories=True, progress=False)
    for name in ("max_car_acc", "rms_car_acc", "rms_car_acc_wk", "max_deck_acc", "t_max_deck_acc", "max_force"):
        np.testing.assert_allclose(getattr(hist, name), getattr(res, name), rtol=1e-8, atol=1e-15, err_msg=name)
    assert hist.histories.car_acc.shape[-1] == 2


def test_secondary_actuators_steer_the_car_body():
    # PID in the secondary suspension regulates the car-body points above the bogies: lower car-body
    # acceleration than passive; SMC with the exact model holds its sliding variable near zero.
    car = vj.zeng2014_trailer_car("secondary")
    bridge = vj.zeng2014_bridge(0.01)
    run = dict(speed=CAR_SPEED, run=vj.Run(dt=2e-4))
    passive = vj.simulate(car, bridge, **run)
    pid = vj.simulate(car, bridge, vj.PID(5e5, 0.0, 2e5), **run)
    assert pid.force.shape[1] == 2
    assert vj.rms(pid.body_acc, pid.t) < 0.7 * vj.rms(passive.body_acc, passive.t)   # measured 0.57
    smc = vj.SMC(alpha=20.0, k=200.0, boundary="sat", phi=1e-3)
    traj = vj.simulate(car, bridge, smc, **run)
    s = np.asarray(smc.sliding_variable(traj))
    assert np.abs(s).max() < 2e-3
    assert vj.rms(traj.body_acc, traj.t) < 0.1 * vj.rms(passive.body_acc, passive.t)


def test_smc_with_the_exact_model_slides_on_a_multi_car_train():
    # the equivalent control is solved block by block (one 4 × 4 input matrix per car)
    tr = mixed_train(2)
    smc = vj.SMC(alpha=20.0, k=200.0, boundary="sat", phi=1e-3)
    traj = vj.simulate(tr, vj.zeng2014_bridge(0.01), smc, speed=CAR_SPEED, run=vj.Run(dt=2e-4, duration=1.2))
    s = np.asarray(smc.sliding_variable(traj))
    assert s.shape[1] == 8 and np.abs(s).max() < 2e-3
    assert np.abs(np.asarray(traj.point_disp)).max() < 1e-4


def test_trains_build_under_jit_and_grad():
    car = vj.zeng2014_trailer_car()
    spread = jax.jit(lambda d: vj.train([car, car], spacing=d).spread)(30.0)
    assert float(spread) == pytest.approx(30.0 + car.spread)
    g = jax.grad(lambda d: vj.train([car, car], spacing=d).spread)(30.0)
    assert float(g) == pytest.approx(1.0)


def test_default_duration_under_grad_of_a_stiffness():
    # the default duration needs only the geometry to be concrete, not every vehicle leaf
    def peak(scale):
        car = vj.Car(**{**vj.zeng2014_trailer_car().__dict__, "k1": 1.4e6 * scale})
        traj = vj.simulate(car, vj.zeng2014_bridge(0.01), speed=CAR_SPEED, run=vj.Run(dt=4e-4))
        return jnp.max(jnp.abs(traj.body_acc))

    assert np.isfinite(float(jax.grad(peak)(1.0)))


@pytest.mark.parametrize("make, message", [
    (lambda: vj.Car(**{**vj.zeng2014_trailer_car().__dict__, "body_mass": -1.0}), "Car.body_mass must be"),
    (lambda: vj.Car(**{**vj.zeng2014_trailer_car().__dict__, "half_wheelbase": 9.0}),
     "bogie_half_distance must exceed"),
    (lambda: vj.Car(**{**vj.zeng2014_trailer_car().__dict__, "k1": [1e6, 1e6]}), "Car.k1 must be a number or 4"),
    (lambda: vj.zeng2014_trailer_car("body"), "Car.actuation must be one of"),
    (lambda: vj.train([vj.zeng2014_trailer_car()] * 2, spacing=10.0), "not behind vehicle 0's last axle"),
    (lambda: vj.train([vj.zeng2014_trailer_car(), vj.paper_bogie()], spacing=30.0), "of one kind"),
    (lambda: vj.train([vj.zeng2014_trailer_car(), vj.zeng2014_trailer_car("secondary")], spacing=30.0),
     "one structure"),
    (lambda: vj.train([], spacing=30.0), "at least one vehicle"),
    (lambda: vj.train([vj.paper_bogie()] * 2), "exactly one of spacing"),
    (lambda: vj.train([vj.paper_bogie()] * 2, positions=[0.0, 10.0, 20.0]), "leading vehicle axis of length"),
    (lambda: vj.train([vj.paper_bogie()] * 3, spacing=[10.0, 10.0, 10.0]), "spacing must be a number or 2"),
    (lambda: vj.Train(vehicles=vj.paper_bogie(), positions=np.zeros(1)), "leading vehicle axis"),
])
def test_bad_cars_and_trains_are_refused_by_name(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_bad_train_runs_are_refused_before_compiling(monkeypatch):
    monkeypatch.setattr(simulate_module, "rollout", lambda *a, **k: pytest.fail("compiled before validating"))
    tr = mixed_train(2)
    with pytest.raises(ValueError, match="PID.kp has 3 entries; the vehicle has 8 actuators"):
        vj.simulate(tr, vj.zeng2014_bridge(), vj.PID(np.ones(3), 0.0, 0.0), speed=CAR_SPEED)
    with pytest.raises(ValueError, match="SMC.model must be the same kind of vehicle"):
        vj.simulate(tr, vj.zeng2014_bridge(), vj.SMC(alpha=10.0, k=1.0, model=vj.paper_bogie()), speed=CAR_SPEED)
    bogies = vj.train([vj.paper_bogie()], spacing=1.0)
    masses = vj.train([vj.sprung_mass(1e3, 1e5)] * 2, spacing=5.0)   # 2 DOFs and 2 actuators too, other blocks
    with pytest.raises(ValueError, match="SMC.model must be the same kind of vehicle"):
        vj.simulate(bogies, vj.paper_bridge(), vj.SMC(alpha=10.0, k=1.0, model=masses), speed=CAR_SPEED)
    with pytest.raises(ValueError, match="Actuator.force_limit must be one limit"):
        vj.simulate(tr, vj.zeng2014_bridge(), vj.PID(1.0, 1.0, 1.0, actuator=vj.Actuator(force_limit=np.ones(3))),
                    speed=CAR_SPEED)
    with pytest.raises(ValueError, match="initial_body"):
        vj.simulate(tr, vj.zeng2014_bridge(), speed=CAR_SPEED, initial_body=(np.zeros(6), np.zeros(6)))
