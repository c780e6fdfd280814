"""Van Henten et al. 2009's design criterion: path length (Eq. 2), dexterity (Eq. 8), their sum (Eq. 9).

Eq. 2's weighting matrix A is diagonal: A = diag(w_i²) with w_i the cost of one unit of joint i, so that
the step cost sqrt(Δγᵀ A Δγ) is the Euclidean norm of the per-unit-weighted step.
- Case 1 (§3.1, as §3.1.3 reads it): unit weights in mm and degrees — one millimetre of a prismatic joint
  costs as much as one degree of a rotation, which is why "the prismatic joint is hardly used".
- Cases 2, 3 (§3.2.2): "the costs of an one mm translation were fixed at one fifth of the costs of an one
  degree of a rotation": w = 1 per degree, 0.2 per mm.

Eq. 8, P_dexterity = (det J Jᵀ)^(1/2m) at the goal configuration γ_N. Our choices (the paper leaves them
open): m = 2, the rows of J being the TCP's x and y in the horizontal slice (the picking angle's row left
out), R columns in mm per radian and P columns in mm per mm (``prismatic_scale`` 1). ASSUMED, from the
paper's own numbers: with these units Table 4's 'in front' PRR (base −599, links 396/300 mm, 34°) gives
about 28 (path) + 9 (1000/dexterity) = 37 against Table 3's 40, and Table 1's PPR (433) needs a dexterity
term of tens, not the ~1160 that a heading row (m = 3) would give it; per-degree R columns would make
1000/dexterity of every R design hundreds, more than Table 1's totals.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest.experiments.design_kinematics import Chain, jacobian

#: Eq. 9: "The weighting factor of 1000 balances the contribution of the two different objectives".
DEXTERITY_WEIGHT = 1000.0


@dataclass(frozen=True)
class CriterionConfig:
    """Weights of Eq. 2 and the units of Eq. 8."""

    rotation_cost_per_deg: float = 1.0       # Eq. 2, both cases
    translation_cost_per_mm: float = 1.0     # Case 1 (§3.1.3); Case 2/3: 0.2 (§3.2.2)
    dexterity_weight: float = DEXTERITY_WEIGHT
    dexterity_rows: int = 2                  # m of Eq. 8: TCP x, y (see the module docstring)
    prismatic_scale: float = 1.0             # mm per mm in J's P columns (Eq. 8's "have to be scaled")

    def weights(self, chain: Chain) -> np.ndarray:
        """The diagonal of Eq. 2's A for ``chain``: w_i² per joint."""
        w = np.where(chain.revolute, self.rotation_cost_per_deg, self.translation_cost_per_mm)
        return w * w


CASE1_CRITERION = CriterionConfig()
CASE2_CRITERION = CriterionConfig(translation_cost_per_mm=0.2)


def path_length(path: np.ndarray, weights: np.ndarray) -> float:
    """Eq. 2: Σ_k sqrt((γ_k − γ_{k−1})ᵀ A (γ_k − γ_{k−1})) with A = diag(``weights``)."""
    d = np.diff(np.asarray(path, float), axis=0)
    return float(np.sqrt((d * d * weights).sum(axis=1)).sum())


def dexterity(chain: Chain, q, config: CriterionConfig) -> np.ndarray:
    """Eq. 8 at each configuration of ``q`` (N, n): (det J Jᵀ)^(1/2m), J the first m rows."""
    jac = jacobian(chain, q)[:, :config.dexterity_rows, :].copy()
    jac[:, :, ~chain.revolute] *= config.prismatic_scale
    det = np.linalg.det(jac @ np.transpose(jac, (0, 2, 1)))
    return np.maximum(det, 0.0) ** (1.0 / (2 * config.dexterity_rows))


def dexterity_term(dex: np.ndarray, config: CriterionConfig) -> np.ndarray:
    """Eq. 9's second term, weight / P_dexterity (inf at a singular goal)."""
    with np.errstate(divide="ignore"):
        return config.dexterity_weight / np.asarray(dex, float)


def performance(path_len: float, dex: float, config: CriterionConfig) -> float:
    """Eq. 9: P = P_path + 1000 / P_dexterity."""
    return float(path_len + dexterity_term(dex, config))
