"""The validator's comparison tolerances from the shadow's measured error
(``python docs/scripts/tolerances.py STUDY_DIR ... > asm/data/shadow_error.json``).

Pools the ``proposals.jsonl`` of soundness studies (``tep-asm study soundness``) and, for
the EKF start the validator uses by default, takes the error of the shadow on an action's
effect: (predicted margin under the action minus under holding) minus the same difference
in truth over the 6-h horizon, and the same for the trip time where every arm trips. The
90th percentile of its magnitude is the tolerance: a difference between an action and
holding smaller than what the shadow misjudges one time in ten is not evidence. Where
``path_errors.jsonl`` files are given too, the 90th percentile of the EKF shadow's 1-h
holding error (pressure, temperature, the worst level) is the plan re-check's deviation
tolerance.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def _q(v: list[float]) -> dict:
    a = np.abs(np.array(v))
    return {"n": int(a.size), "median": round(float(np.median(a)), 4), "p90": round(float(np.percentile(a, 90)), 4)}


def main(dirs: list[str]) -> int:
    p, t, tt, dp, dt, dl = [], [], [], [], [], []
    for d in dirs:
        for line in (Path(d) / "proposals.jsonl").read_text().splitlines():
            e = json.loads(line)["effect_error"]["ekf"]
            if e["pressure_kpa"] is not None:
                p.append(e["pressure_kpa"])
                t.append(e["temperature_c"])
            if e["trip_time_h"] is not None:
                tt.append(e["trip_time_h"])
        errors = Path(d) / "path_errors.jsonl"
        if errors.is_file():
            for line in errors.read_text().splitlines():
                e = json.loads(line)
                if e["start"] == "ekf" and e["lead_h"] == 1.0 and e["pressure_kpa"] is not None:
                    dp.append(e["pressure_kpa"])
                    dt.append(e["temperature_c"])
                    dl.append(max(abs(v) for v in e["level_pct"].values()))
    doc = {"source": "tep-asm study soundness, EKF start, 6-h horizon: " + ", ".join(dirs),
           "effect_error": {"pressure_margin_kpa": _q(p), "temperature_margin_c": _q(t), "trip_time_h": _q(tt)}}
    if dp:
        doc["holding_error_1h"] = {"pressure_kpa": _q(dp), "temperature_c": _q(dt), "level_pct": _q(dl)}
    print(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    if len(sys.argv) < 2:
        print("usage: tolerances.py STUDY_DIR [STUDY_DIR ...]", file=sys.stderr)
        raise SystemExit(2)
    raise SystemExit(main(sys.argv[1:]))
