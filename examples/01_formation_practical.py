"""Seed §4.8, first simulation: persistent disturbances, practical convergence (Fig. 4.3).

N = 4 agents in the plane, graph of Fig. 4.2, kp = 0.5, kv = 1, delta0 = 0.2,
lambda_delta = 0.45, delta_inf = 0.02, varsigma0 = 5, lambda_varsigma = 0.4,
varsigma_inf = 0.5, alpha = 0.05, 40 s. The seed gives no initial conditions: random ones
with a fixed seed. Run: ``python examples/01_formation_practical.py --out figures``.
"""

from _figures import formation_example, out_dir
from planner.planners.formation import FormationConfig


def main() -> None:
    out = out_dir(__doc__.splitlines()[0], "figures")
    formation_example(
        FormationConfig(delta_inf=0.02, varsigma_inf=0.5, t_final=40.0),
        out,
        "fig4_3_formation_practical.png",
        "Persistent disturbances: practical convergence (seed Fig. 4.3)",
    )


if __name__ == "__main__":
    main()
