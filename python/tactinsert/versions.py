"""Versions of the software a result is produced with (``tactinsert info``, Table I's header).

A trained actor or a physics step can change with torch's or MuJoCo's version, so every
published result names them; ``constraints.txt`` pins the ones of the committed results.
"""

from __future__ import annotations

import platform


def software_versions() -> dict[str, str]:
    """Python and the dependencies that decide a result's numbers, by name."""
    import gymnasium
    import mujoco
    import numpy
    import torch

    from tactinsert import __version__

    return {
        "tactinsert": __version__,
        "python": platform.python_version(),
        "numpy": numpy.__version__,
        "mujoco": mujoco.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
    }


def software_line() -> str:
    """``software_versions`` as one sentence."""
    return "Software: " + ", ".join(f"{k} {v}" for k, v in software_versions().items()) + "."
