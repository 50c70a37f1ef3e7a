"""Tiny tracker CSV files for the task-free tests: environments a constant-velocity model finds easy or hard."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from scl_framework.core.frame import DT


def write_stream(path: Path, kind: str, seconds: float, agents: int = 3) -> Path:
    """``straight``: agents walk straight lines (constant velocity is exact); ``circles``: they walk
    circles of 2 m radius at 1.2 m/s (constant velocity is off by metres within 3 s)."""
    rows = ["time,id,x,y,vx,vy"]
    for k in range(round(seconds / DT)):
        t = k * DT
        for agent in range(agents):
            if kind == "straight":
                pos, vel = np.array([1.2 * t, 3.0 * agent]), np.array([1.2, 0.0])
            else:
                w = 1.2 / 2.0
                phase = w * t + agent
                pos = np.array([8.0 * agent + 2 * np.cos(phase), 2 * np.sin(phase)])
                vel = np.array([-1.2 * np.sin(phase), 1.2 * np.cos(phase)])
            rows.append(f"{t:.1f},{agent},{pos[0]:.4f},{pos[1]:.4f},{vel[0]:.4f},{vel[1]:.4f}")
    path.write_text("\n".join(rows) + "\n")
    return path
