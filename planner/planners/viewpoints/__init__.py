"""The ``viewpoints`` planner: a global multi-UAV viewpoint plan and a makespan lower bound.

What the best single-UAV tools do (choose views that see everything, then route through
them), for a team: the same scenario, camera/perception model, vehicle limits, clearance,
separation, gimbal band and floor as the other planners.

1. :mod:`.candidates` -- safe camera poses at the standoff around cells of landmarks and,
   where those miss some, around single landmarks; what each sees, with occlusion, from
   the scenario's perception model;
2. :mod:`.setcover` -- the cheapest set of poses that sees every reachable landmark
   (``overlap`` times): lazy greedy always, the LP relaxation by warm-started row
   generation (a certified bound) and its rounding, the exact HiGHS ILP over every option on
   instances up to ``exact_max_candidates`` and over the LP's support above;
3. :mod:`.routing` -- collision-free travel times on the roadmap, min-makespan VRP with
   PyVRP, battery sorties; :mod:`.pruning` -- after routing, stops dropped, replaced by
   poses nearer the route or merged while the team's time shrinks (views that add up);
4. :mod:`.schedule` -- timed trajectories, waits for separation;
5. :mod:`.bound` -- lower bounds on the makespan (any planner / stop-and-shoot);
6. :mod:`.run` -- :func:`plan`, the planner entry of :data:`planner.plan.PLANNERS`.

Every solver stage ends on a deterministic limit (VRP iterations, ILP nodes, LP iterations or
its own convergence), wall-clock caps being safety nets, so a scenario gives the same plan and
bounds on any machine under any load; result.json says when a cap was reached.

result.json carries ``mission_time_s``, ``lower_bound_s`` and ``optimality_gap``, and
under ``viewpoints`` the cover figures (greedy, ILP, LP, log guarantee), timing and the
per-UAV viewpoint order (``agent_order``, indices into ``viewpoints.poses``).
"""

from planner.planners.viewpoints.config import ViewpointsConfig
from planner.planners.viewpoints.run import plan, plan_viewpoints

__all__ = ["ViewpointsConfig", "plan", "plan_viewpoints"]
