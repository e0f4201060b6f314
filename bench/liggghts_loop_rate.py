"""Particle-steps per second of each LIGGGHTS run in a log (one JSON line per `run`), counted like dem.bench:
the sum over steps of the atoms in the system, from the thermo rows (atoms column) and the loop times."""
import json
import re
import sys


def phases(log_text: str):
    """Yield (steps, particle_steps, loop_s) for each `run` block of a LIGGGHTS log."""
    rows, out = [], []
    for line in log_text.splitlines():
        m = re.match(r"^\s+(\d+)\s+[-0-9.e+]+\s+(\d+)\s", line)
        if m:
            rows.append((int(m.group(1)), int(m.group(2))))
        loop = re.match(r"^Loop time of ([0-9.e+]+) on", line)
        if loop:
            steps = rows[-1][0] - rows[0][0]
            # trapezoid over the thermo rows (atoms change only as grains leave the box); the grains are
            # inserted on the first step, after the step-0 row that still counts none
            ps = sum((b[0] - a[0]) * ((a[1] or b[1]) + b[1]) / 2 for a, b in zip(rows, rows[1:]))
            out.append((steps, ps, float(loop.group(1))))
            rows = []
    return out


if __name__ == "__main__":
    text = open(sys.argv[1]).read()
    procs = int(sys.argv[2])
    for name, (steps, ps, loop_s) in zip(("settle", "discharge"), phases(text)):
        print(json.dumps({"phase": name, "code": "LIGGGHTS 3.8", "processes": procs, "steps": steps,
                          "particle_steps": round(ps), "wall_s": loop_s, "particle_steps_per_s": round(ps / loop_s)}))
