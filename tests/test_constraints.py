"""Constrained tuning (tuning.constraints): the augmented Lagrangian ends feasible, at the constrained
optimum a brute-force scan finds, says which constraints bind, leaves an inactive one without effect,
and refuses bad constraints by name before compiling."""

import json

import numpy as np
import pytest

import tuning
import vbi_jax as vj
from tuning import constraints as cons
from tuning import loop

SPEED = 300 / 3.6
BOGIE, BRIDGE = vj.paper_bogie(), vj.paper_bridge()
RUN = vj.Run(duration=0.4)
ACTUATOR = vj.Actuator(force_limit=1e3, tau=5e-3)
KP, KI = 2.6e4, 6.3e4
LIMIT = 300.0  # [N]: on this 0.4 s record the peak force rises from 82 N (kd = 1e3) to 414 N (kd = 1e7): it binds
ONLY_KD = tuning.Gains(names=("kd",))


def pid(kd):
    return vj.PID(KP, KI, kd, actuator=ACTUATOR)


@pytest.fixture(scope="module")
def constrained():
    return tuning.tune(BOGIE, BRIDGE, pid(1e4), speeds=SPEED, run=RUN, gains=ONLY_KD,
                       constraints={"max_force": LIMIT, "max_wheel_unloading": 0.6})


def test_the_constrained_optimum_is_the_best_feasible_point_of_a_scan(constrained):
    # The problem in one gain: the RMS body acceleration falls and the peak force rises with kd, so the
    # constrained optimum lies on max_force = LIMIT.  A scan of 49 kd values (one vmapped sweep, the
    # simulator's own metrics, independent of the tuner) brackets it: the tuned kd must lie between the
    # last feasible and the first infeasible scan point, and be at least as good as every feasible one.
    kds = np.geomspace(1e3, 1e7, 49)
    res = vj.sweep(BOGIE, BRIDGE, vj.batch([pid(k) for k in kds]), SPEED,
                   run=RUN)
    peak, rms = np.max(res.max_force, axis=1), res.rms_body_acc
    assert np.all(np.diff(rms) < 0) and np.all(np.diff(peak) > 0)  # the premise of the bracket
    feasible = peak <= LIMIT
    last = np.flatnonzero(feasible).max()
    kd = float(constrained.gains()["kd"])
    after = constrained.metrics["after"]
    assert kds[last] <= kd <= kds[last + 1]
    assert after["mean"]["rms_body_acc"] <= rms[last] * (1 + 1e-9)
    report = after["constraints"]
    assert report["max_force"]["ratio"] <= 1 + cons.Constraints().tol
    assert report["max_force"]["binding"] and report["max_force"]["multiplier"] > 0
    assert report["max_wheel_unloading"]["satisfied"] and not report["max_wheel_unloading"]["binding"]
    assert report["max_wheel_unloading"]["multiplier"] == 0.0
    assert constrained.status != "infeasible"


def test_the_result_is_what_the_simulator_measures(constrained):
    tr = vj.simulate(BOGIE, BRIDGE, constrained.controller, speed=SPEED, run=RUN)
    s = vj.summary(tr)
    report = constrained.metrics["after"]["constraints"]
    assert max(s["max_force"]) == pytest.approx(report["max_force"]["value"], rel=1e-10)
    assert max(s["max_wheel_unloading"]) == pytest.approx(report["max_wheel_unloading"]["value"], rel=1e-10)
    j = constrained.to_json()
    json.dumps(j, allow_nan=False)
    assert j["settings"]["constraints"] == {"max_force": LIMIT, "max_wheel_unloading": 0.6}
    assert len(j["rounds"]) == len(constrained.rounds) >= 2
    assert len(constrained.history["round"]) == len(constrained.history["cost"])


def test_an_inactive_constraint_changes_nothing():
    # A limit above the unconstrained optimum's peak force: the augmented term is zero all along, so the
    # tuning takes the same iterations to the same gains in one round.
    free = tuning.tune(BOGIE, BRIDGE, pid(1e4), speeds=SPEED, run=RUN, gains=ONLY_KD)
    loose = tuning.tune(BOGIE, BRIDGE, pid(1e4), speeds=SPEED, run=RUN, gains=ONLY_KD,
                        constraints={"max_force": 5e3})
    assert loose.gains()["kd"] == pytest.approx(free.gains()["kd"], rel=1e-12)
    assert len(loose.rounds) == 1 and loose.metrics["after"]["constraints"]["max_force"]["multiplier"] == 0.0
    assert not loose.metrics["after"]["constraints"]["max_force"]["binding"]
    assert "constraints" not in free.to_json()["settings"] and "rounds" not in free.to_json()


def test_the_multiplier_update_and_penalty_growth():
    c = cons.parse({"max_force": 1.0})
    lam, rho, done = cons.next_round(c, [0.2], np.zeros(1), 10.0, np.inf)
    assert lam.tolist() == [2.0] and rho == 10.0 and not done  # first round: no growth yet
    lam, rho, done = cons.next_round(c, [0.15], lam, rho, 0.2)
    assert rho == 100.0 and not done  # the violation did not shrink fourfold
    lam, rho, done = cons.next_round(c, [-0.5], np.asarray([3.0]), 10.0, 0.2)
    assert lam.tolist() == [0.0] and done  # inactive: the multiplier drops to zero, feasible
    lam, rho, done = cons.next_round(c, [-0.05], np.asarray([3.0]), 10.0, 0.2)
    assert lam[0] == pytest.approx(2.5) and not done  # positive multiplier, not yet active: not complementary
    # ψ: zero for an inactive constraint with no multiplier, ρ g²/2 for a violated one
    assert float(cons.augmented(np.asarray([-0.1]), np.zeros(1), 10.0)) == 0.0
    assert float(cons.augmented(np.asarray([0.1]), np.zeros(1), 10.0)) == pytest.approx(0.05)


@pytest.mark.parametrize("constraints, match", [
    ({"max_speed": 1.0}, "constraint 'max_speed' is unknown"),
    ({"max_force": 0.0}, r"constraint limit of 'max_force' must be a finite number > 0 \[N\]"),
    ({"max_force": -5.0}, "constraint limit of 'max_force'"),
    ({"max_force": float("nan")}, "constraint limit of 'max_force'"),
    ({"max_stroke": True}, r"constraint limit of 'max_stroke' must be a finite number > 0 \[m\]"),
    ({"max_force": "900"}, "constraint limit of 'max_force'"),
    ("max_force<900", "constraints must be None, a dict"),
    (tuning.Constraints(("max_force",), (900.0,), tol=0.0), r"Constraints.tol must be a number in \(0, 1\)"),
    (tuning.Constraints(("max_force",), (900.0,), max_rounds=0), r"Constraints.max_rounds must be an integer"),
    (tuning.Constraints(("max_force", "max_force"), (900.0, 800.0)), "name a metric twice"),
    (tuning.Constraints(("max_force",), ()), "the same length"),
])
def test_bad_constraints_are_refused_before_compiling(monkeypatch, constraints, match):
    def boom(*a, **k):
        raise AssertionError("reached the optimiser")
    monkeypatch.setattr(loop, "run", boom)
    with pytest.raises(ValueError, match=match):
        tuning.tune(BOGIE, BRIDGE, pid(1e4), speeds=SPEED, run=RUN, constraints=constraints)


def test_a_vectorised_pareto_refuses_constraints(monkeypatch):
    monkeypatch.setattr(loop, "run", lambda *a, **k: (_ for _ in ()).throw(AssertionError("reached the optimiser")))
    with pytest.raises(ValueError, match=r"pareto\(vectorize=True\) takes no constraints"):
        tuning.pareto(BOGIE, BRIDGE, pid(1e4), speeds=SPEED, force_limits=[300.0, 600.0], vectorize=True,
                      run=RUN, constraints={"max_stroke": 0.02})
