"""The paper's Table I as data, and the constants of its evaluation protocol.

Dong et al., "Tactile-RL for Insertion: Generalization to Objects of Unknown Geometry",
ICRA 2021, Sec. V ("Results") and Table I. Numbers are copied exactly as printed (some cells
carry more digits than others, e.g. 42.46 % and 99.15 %). Units here are SI (metres, radians);
success rates are percentages as in the paper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType

from tactinsert.sim.objects import NOVEL_OBJECTS, TRAINING_OBJECTS

# --- evaluation protocol (Sec. V: 250 trials per object, x, y in [-5, 5] mm, theta in
# [-10, 10] deg, uniform; Sec. IV-C: at most 15 attempts, hole environment) -----------------
EVAL_ENV: str = "hole"
EVAL_XY_RANGE: float = 0.005  # m, half-width of the uniform x and y error
EVAL_THETA_RANGE: float = math.radians(10.0)  # rad, half-width of the uniform yaw error
EVAL_TRIALS_PER_OBJECT: int = 250
MAX_ATTEMPTS: int = 15
CONFIDENCE: float = 0.95  # of the Wilson interval we report beside each success rate

# --- training protocol, for reference (Sec. IV-B, V-A) -------------------------------------
TRAIN_XY_RANGE: float = 0.006  # m
TRAIN_THETA_RANGE: float = math.radians(10.0)  # rad
PAPER_RL_STAR_ATTEMPTS: int = 3000  # "3000 data in total"
PAPER_RL_STAR_EPISODES: int = 500  # 25 + 150 + 300 episodes over the stages, about 500

# --- Table I: columns (objects) and rows (policies) ----------------------------------------
# Column order of the paper's table: the catalogue's training objects, then the novel ones.
TABLE_OBJECTS: tuple[str, ...] = TRAINING_OBJECTS + NOVEL_OBJECTS

OBJECT_LABELS: MappingProxyType[str, str] = MappingProxyType(
    {
        "cylinder": "Cylinder",
        "hexagon": "Hexagonal cyl.",
        "ellipse": "Elliptical cyl.",
        "cuboid": "Cuboid",
        "big_bottle": "Big bottle",
        "small_bottle": "Small bottle",
        "charger": "Phone charger",
        "paper_box": "Paper box",
    }
)

# The five policies of Table I, by the name of the training config that produces each.
POLICIES: tuple[str, ...] = ("rl_star", "sl", "rl_no_curriculum", "rl_rgb", "rl_ft")
POLICY_LABELS: MappingProxyType[str, str] = MappingProxyType(
    {
        "rl_star": "RL*",
        "sl": "SL",
        "rl_no_curriculum": "RL w/o curriculum",
        "rl_rgb": "RL RGB",
        "rl_ft": "RL F/T",
        "rl_srl": "RL SRL",
    }
)


@dataclass(frozen=True)
class Cell:
    """One cell of Table I: success rate (%) and mean attempts over successful trials."""

    success: float
    attempts: float


def _row(*pairs: tuple[float, float]) -> MappingProxyType[str, Cell]:
    assert len(pairs) == len(TABLE_OBJECTS)
    return MappingProxyType({o: Cell(s, a) for o, (s, a) in zip(TABLE_OBJECTS, pairs, strict=True)})


TABLE_I: MappingProxyType[str, MappingProxyType[str, Cell]] = MappingProxyType(
    {
        "rl_star": _row(
            (97.1, 2.96), (97.1, 3.83), (98.0, 2.34), (89.6, 5.42),
            (80.8, 3.53), (96.7, 2.10), (96.8, 2.55), (70.1, 7.91),
        ),
        "sl": _row(
            (84.7, 3.04), (70.0, 3.34), (93.7, 2.60), (15.2, 3.83),
            (27.0, 4.23), (76.3, 2.02), (42.46, 5.10), (18.3, 3.58),
        ),
        "rl_no_curriculum": _row(
            (99.1, 2.97), (89.5, 5.41), (98.0, 4.15), (57.1, 11.3),
            (30.3, 8.79), (36.23, 11.8), (71.2, 6.69), (9.01, 7.32),
        ),
        "rl_rgb": _row(
            (98.8, 2.26), (93.1, 2.65), (99.15, 2.42), (88.0, 5.35),
            (37.8, 5.49), (95.7, 3.16), (74.1, 4.92), (13.4, 8.35),
        ),
        "rl_ft": _row(
            (100.0, 1.82), (89.3, 3.26), (99.15, 2.52), (61.2, 5.35),
            (99.5, 2.48), (95.2, 3.82), (53.5, 6.53), (54.1, 8.35),
        ),
    }
)  # fmt: skip

# Table I also prints a sixth row, "RL SRL", that the text never describes; it is kept here for
# completeness but is not one of the five policies we reproduce.
TABLE_I_EXTRA: MappingProxyType[str, MappingProxyType[str, Cell]] = MappingProxyType(
    {
        "rl_srl": _row(
            (100.0, 1.82), (89.3, 3.26), (91.8, 2.68), (98.0, 3.56),
            (99.5, 2.48), (95.2, 3.82), (53.5, 6.53), (54.1, 8.35),
        ),
    }
)  # fmt: skip


def paper_mean_success(policy: str, objects: tuple[str, ...]) -> float:
    """The paper's success rate (%) of ``policy`` averaged over ``objects`` (unweighted)."""
    row = TABLE_I[policy]
    return sum(row[o].success for o in objects) / len(objects)


# Targets of the reproduction issue: RL* at or above the paper on every training object, at
# least 86 % averaged over the novel objects (the paper's 86.1 %), and no more attempts.
RL_STAR_NOVEL_MEAN_TARGET: float = 86.0
