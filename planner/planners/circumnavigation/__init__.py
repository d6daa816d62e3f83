"""Cloud-supported circumnavigation in balanced formation (seed ch. 5).

N UAVs orbit a target (by default the structure's vertical axis) at distance ``D_star``,
counterclockwise, and spread out until consecutive UAVs are ``2 pi / N`` apart. Nobody
talks to anybody: each UAV

* measures the target's bearing only now and then (event-triggered, eq. 5.10: whenever its
  estimated bearing has turned a quarter turn since the last measurement) and in between
  assumes the target sits ``D_star`` ahead along the last measured bearing (eq. 5.6);
* flies ``u = D_star * omega * perp(phi_hat)`` (eq. 5.5b): it circles its own target
  estimate at radius ``D_star`` with angular speed ``omega`` (eq. 5.7);
* now and then accesses a shared repository (Table 5.1: one packet per UAV with the time of
  its latest access, its estimated bearing then, its angular speed and the time of its
  next access), predicts where the next UAV around the ring is now, estimates the gap
  ``beta_hat`` to it (eq. 5.9) and sets ``omega = kappa * (alpha + beta_hat)`` (eq. 5.5a):
  a UAV with a large gap ahead speeds up.

When to access next is decided at the access itself (self-triggered):

* **Rule A** (analytic, eqs 5.24-5.28): keep a computable bound ``sigma(t)`` on the error
  ``e_i = beta_hat_i - beta_i`` below the threshold ``varsigma(t) = varsigma_inf +
  (varsigma_0 - varsigma_inf) exp(-lambda_varsigma t)``; the gaps then reach consensus
  (Lemmas 5.2-5.3).
* **Rule B** (heuristic, eq. 5.29): access again after sweeping an angle ``beta_hat``.

Deviations from the printed seed, all on the safe side:

* eq. 5.9 rotates the downloaded bearing *clockwise*; bearings turn counterclockwise under
  eq. 5.7, so the prediction here rotates it counterclockwise (by ``omega_j * age``).
* the unknown part of the Rule A bound (after the neighbour's next access) integrates
  ``|omega_i - omega_j| <= kappa (gamma_i eta + varsigma_i + varsigma_j)``, capped by
  ``kappa 2 pi`` (gaps live in [0, 2 pi)), where ``eta`` is eq. 5.23 with the constant of
  ``||exp(-kappa R t)|| <= c_R exp(-kappa lambda t)`` computed rather than assumed 1, and
  ``gamma_i = 1`` except ``sqrt(N - 1)`` for the UAV whose gap difference is not an edge of
  the spanning tree (the seed's ``gamma_5 = 2`` for N = 5). The seed's eq. 5.26 bounds
  ``omega_j`` by ``kappa (eta + varsigma_j)``, which misses ``alpha`` and the gap itself.
* the known part is eq. 5.27 as printed by default (``rule_a_bound="seed"``: the sum of both
  angular speeds, conservative); ``"tight"`` uses ``|omega_i,k - omega_j,h|``.

Seed fidelity (§5.5, checked by :mod:`planner.thesis.ch5` and ``bench/
circumnavigation_rules.py``), with the printed constants (kappa = 1, alpha = 0.5,
varsigma_i,0 = 10, lambda_varsigma = 0.68, gamma_5 = 2, lambda = 0.69): Rule B's
convergence time, accesses and frequencies match. Rule A converges about as fast, but with
exact event times it makes ~2x the printed 316 accesses before convergence and its
post-convergence frequency diverges: the bound (5.27) grows at omega_i + omega_j ~ 3.5 rad/s
against a threshold that tends to 0, so the interval between accesses shrinks like
e^{-0.68 t}. The seed's finite 203 Hz after convergence is the signature of a fixed-step
simulation checking the trigger once per step: 5 agents / 203 Hz = 0.0246 s. With
``access_step = 0.025`` (trigger checked on a 25 ms grid) the runs give ~200 Hz after
convergence, ~50 Hz before it (seed: 50 Hz) and ~360-390 accesses before convergence, the
rest of the gap following the convergence time of the drawn initial conditions. The exact
rule stays the default (it is what the lemmas analyse); ``access_step`` documents the seed.

The package: :mod:`.config` (scenario section), :mod:`.geometry` (ring gaps, starts),
:mod:`.rule_a` (the Rule A bound), :mod:`.simulation` (:func:`simulate`), :mod:`.mission`
(:func:`plan` for a structure).

Real-vehicle additions: :func:`plan` lowers ``kappa`` (rather than clipping omega, which
would stall the consensus) so that the horizontal speed plus the climb speed never exceed
``vehicle.v_max``; optional altitude stagger between UAVs (vertical deconfliction); UAVs orbit at one altitude or climb through a
list of altitudes (each level is finished when the formation has converged there and every
UAV has swept its ``laps * 2 pi / N`` sector); the camera looks at the UAV's own target
estimate. Between events the motion is an exact circular arc, so :func:`simulate` is
event-driven and exact (no integration step).
"""

from planner.planners.circumnavigation.config import CircumnavigationConfig
from planner.planners.circumnavigation.geometry import gap_target, random_circle_starts, ring_gaps, ring_winding
from planner.planners.circumnavigation.mission import default_geometry, plan
from planner.planners.circumnavigation.rule_a import RuleABound, ring_bound_terms
from planner.planners.circumnavigation.simulation import CircumnavigationRun, simulate

__all__ = [
    "CircumnavigationConfig",
    "CircumnavigationRun",
    "simulate",
    "ring_gaps",
    "ring_winding",
    "gap_target",
    "random_circle_starts",
    "default_geometry",
    "plan",
    "RuleABound",
    "ring_bound_terms",
]
