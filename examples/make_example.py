"""Regenerate ``examples/scan.ply`` and ``examples/scan_truth.json`` (an analytic pin + plate scan).

Run: ``.venv/bin/python examples/make_example.py``. Deterministic (seed 7).
"""

from __future__ import annotations

import json
from pathlib import Path

from pinpose.frame import euler_zyx_deg, frame_from_normal
from pinpose.io import atomic_write, write_ply
from pinpose.testing import analytic_scene

HERE = Path(__file__).parent


def main() -> None:
    s = analytic_scene(seed=7, diameter_mm=62.0, protrusion_mm=34.0, distance_mm=520.0, tilt_deg=(6.0, -4.0, 15.0),
                       offset_mm=(12.0, -8.0), noise_mm=0.3, width=512, height=384)
    write_ply(HERE / "scan.ply", s["points"])
    truth = {
        "scene": "examples/scan.ply",
        "units": "mm",
        "note": "analytic plate + pin seen from one side (pinpose.testing.analytic_scene, seed 7); already pin + plate",
        "pins": [{
            "id": 0,
            "center_mm": s["center_mm"].tolist(),
            "normal": s["normal"].tolist(),
            "euler_deg": euler_zyx_deg(frame_from_normal(s["normal"]).rotation),
            "diameter_mm": s["diameter_mm"],
            "protrusion_mm": s["protrusion_mm"],
            "pin_range_mm": list(s["pin_range_mm"]),
        }],
    }
    with atomic_write(HERE / "scan_truth.json", "w") as fh:
        json.dump(truth, fh, indent=2)
    print(f"wrote {len(s['points'])} points")


if __name__ == "__main__":
    main()
