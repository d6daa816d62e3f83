"""Event-triggered anisotropic coverage with landmark handover (thesis chapter 6).

Every UAV ``i`` owns a set ``L_i`` of landmarks (the sets partition all landmarks) and
climbs the gradient of its own share of the coverage (eq. 6.16)::

    Gamma_i = sum_{j in L_i} f(p_i, n_i; q_j, m_j) + sum_{b in B_i} phi(p_i, b)     (6.33)
    Gamma   = sum_i Gamma_i + sum_{i<k} phi(p_i, p_k)                             (6.36)

    v_i   = s_i dGamma/dp_i                     (6.16a, 6.37)
    ndot_i = s'_i (I - n_i n_i^T) dGamma/dn_i   (6.16b; omega_i = n_i x dGamma/dn_i)

where ``s_i, s'_i > 0`` are per-agent gains (optionally divided by ``|L_i|``, see
:class:`CoverageConfig`) and the result is saturated at the vehicle's speed and turn-rate
limits -- a positive rescaling of an ascent direction, so ``Gamma`` stays nondecreasing
along the flow. ``phi(p, b) = 1/rho^2 - 1/|p - b|^2`` inside the radius ``rho`` (6.32),
made C^1 by default (see :func:`barrier`), is the collision barrier; its bodies are the
landmarks themselves (as in the seed's cylinder simulation), the structure's surface
inflated by ``vehicle.min_clearance`` (through :class:`planner.geometry.surface.SurfaceQuery`)
and the other UAVs inflated by ``vehicle.min_separation``. A safety projection keeps every
step out of the inflated zones even when the explicit step would overshoot.

At a communication instant agent ``i`` hands every landmark it owns that the recipient
``k`` perceives strictly better over to ``k`` (6.20), so ``Gamma`` never decreases (lemma
6.2). Agent ``i`` initiates when at least ``eps_t`` has passed since its previous
initiation and it has nearly stopped, ``|v_i| < eps_v`` and ``|omega_i| < eps_omega``
(6.23-6.24); recipients cycle through the other agents. The run converges to a generalized
Voronoi tessellation (definition 6.1); :func:`voronoi_residuals` measures the distance.

The final poses are surveillance stations: :func:`plan` turns each UAV's simulated path
into a mission (fly to the station, hold, fly back along the same collision-free path).

Perception is ``footprint6`` (eq. 6.10) by default; any model of :mod:`planner.perception`
(e.g. the real ``camera``) can replace it. Models with a bounded support are culled with a
KD-tree refreshed with a motion margin; occluding models get a visibility matrix refreshed
at a coarser rate than the control step.

Modules: :mod:`~planner.planners.coverage.config` (parameters), :mod:`.objective` (footprint
sums, barriers, handover), :mod:`.voronoi` (definition 6.1 residuals), :mod:`.run` (the
simulation), :mod:`.result` (the planner entry point).
"""

from planner.planners.coverage.config import MAX_STEPS, CoverageConfig
from planner.planners.coverage.objective import Ascent, BarrierTerms, CoverageObjective, barrier, handover
from planner.planners.coverage.result import make_model, plan, result_from_run, surveillance_missions
from planner.planners.coverage.run import CoverageRun, simulate
from planner.planners.coverage.voronoi import VoronoiResiduals, count_misassigned, voronoi_residuals

__all__ = [
    "MAX_STEPS",
    "CoverageConfig",
    "CoverageObjective",
    "CoverageRun",
    "VoronoiResiduals",
    "Ascent",
    "BarrierTerms",
    "barrier",
    "handover",
    "count_misassigned",
    "voronoi_residuals",
    "simulate",
    "make_model",
    "surveillance_missions",
    "result_from_run",
    "plan",
]
