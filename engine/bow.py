"""The bow: friction laws and Schelleng's limits.

Friction (PHYSICS.md 3): the string sticks while the force needed to keep the
bow point moving with the bow stays below mu_s F_N; otherwise it slips with
mu(dv) F_N against the relative velocity dv:

- ``hyperbolic``:  mu(dv) = mu_d + (mu_s - mu_d) v0 / (v0 + |dv|)
  (artifastring's violin fit 0.64 / 0.27 / 0.3 m/s; classic set 0.8 / 0.3 / 0.2)
- ``exponential``: mu(dv) = mu_d + (mu_s - mu_d) exp(-|dv| / v0)

Schelleng (JASA 53, 1973): Helmholtz motion exists between
F_max = 2 Z0 v_b / (beta (mu_s - mu_d)) and F_min = Z0^2 v_b / (2 R beta^2 (mu_s - mu_d)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

LAWS = ("hyperbolic", "exponential")


@dataclass(frozen=True)
class FrictionSpec:
    law: str
    mu_s: float
    mu_d: float
    v0_mps: float

    @property
    def law_index(self) -> int:
        return LAWS.index(self.law)

    def mu(self, dv_mps: float) -> float:
        dmu = self.mu_s - self.mu_d
        x = abs(dv_mps)
        if self.law == "hyperbolic":
            return self.mu_d + dmu * self.v0_mps / (self.v0_mps + x)
        return self.mu_d + dmu * math.exp(-x / self.v0_mps)


def schelleng_fmax_n(z0_kg_s: float, bow_speed_mps: float, beta: float,
                     friction: FrictionSpec, *, corrected: bool = False) -> float:
    """Maximum bow force for Helmholtz motion.

    ``corrected``: take mu_d as the friction at the Helmholtz slip speed v_b/beta
    instead of the plateau (PHYSICS.md 4: it collapses the spread across speeds).
    """
    mu_d = friction.mu(abs(bow_speed_mps) / beta) if corrected else friction.mu_d
    return 2.0 * z0_kg_s * abs(bow_speed_mps) / (beta * (friction.mu_s - mu_d))


def schelleng_fmin_n(z0_kg_s: float, bow_speed_mps: float, beta: float,
                     friction: FrictionSpec, bridge_resistance_kg_s: float) -> float:
    return (z0_kg_s ** 2 * abs(bow_speed_mps)
            / (2.0 * bridge_resistance_kg_s * beta ** 2 * (friction.mu_s - friction.mu_d)))
