"""What an offline run costs, beside the machine's floor measured in the same run.

    python bench/offline.py [--repeats 5] [--short 2] [--long 20]

1. `simulate --scenario generic_orbit` (the command, with its trajectory.csv, metrics.json and
   run.mcap) in milliseconds of wall time per simulated second: the marginal cost, (long run -
   short run) / (long - short) seconds, so that start-up and imports cancel out; medians of
   `repeats` runs of each, interleaved. Beside it the same split in one process: the closed loop
   (`closed_loop.simulate`) and the bag (`write_offline_run`).
2. The same closed loop as a plain C loop (Eq. (1) by RK4 with 10 substeps, the AFSMC law with
   its fuzzy term at 1 kHz, the generic orbit: the arithmetic of bench/core.py's bare loop),
   compiled here with gcc -O2, and the ratio C / simulate (1 would be the machine's floor).
3. The CDR fast path against rclpy: one reference window of 2001 points (2 s at 1 kHz) encoded
   by `codec.encode_window`, by `codec.window_rows` (many windows at once, per window), and by
   rclpy (building the JointTrajectory message, then `serialize_message`).

Targets (issue of the offline path): simulate at most 40 ms per simulated second.
"""

from __future__ import annotations

import argparse
import math
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from core import CONFIG, DISTURBANCE, NOMINAL, PLANT  # noqa: E402

from afsmc_common import codec  # noqa: E402

C_LOOP = r"""
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static const double centres[] = {CENTRES_LIST};
enum { RULES = sizeof centres / sizeof centres[0] };

static double accel(double t, double x, double v, double u) {
    double sign = v > 0 ? 1.0 : (v < 0 ? -1.0 : 0.0);
    return H * (sqrt(AB2 - AB * cos(W * t)) - AMB) - CZ * v - CK * x - CM * sign - CG * sin(x)
           + H * u + BIAS + AMP * sin(FREQ * t + PHASE);
}

int main(int argc, char **argv) {
    long steps = atol(argv[1]);
    double P[RULES] = {0};
    double phi = 0.0, phi_dot = 0.0, dt = 1e-4, period = 1e-3;
    double omega_ref = 2 * M_PI, amplitude = 2.3;
    struct timespec start, end;
    clock_gettime(CLOCK_MONOTONIC, &start);
    for (long step = 0; step < steps; ++step) {
        double t = step * 1000000 / 1e9;
        double s_ref = sin(omega_ref * t);
        double phi_d = amplitude * s_ref, phi_dot_d = amplitude * omega_ref * cos(omega_ref * t);
        double phi_ddot_d = -amplitude * omega_ref * omega_ref * s_ref;
        double e = phi - phi_d, e_dot = phi_dot - phi_dot_d;
        double s = e_dot + LAM * e;
        int r = 0;
        while (r < RULES && centres[r] <= s) ++r;
        r = r - 1 < 0 ? 0 : (r - 1 > RULES - 2 ? RULES - 2 : r - 1);
        double wgt = (s - centres[r]) / (centres[r + 1] - centres[r]);
        wgt = wgt < 0 ? 0 : (wgt > 1 ? 1 : wgt);
        double p_hat = (1.0 - wgt) * P[r] + wgt * P[r + 1];
        double sign = phi_dot > 0 ? 1.0 : (phi_dot < 0 ? -1.0 : 0.0);
        double f_hat = NH * (sqrt(NAB2 - NAB * cos(NW * t)) - NAMB) - NZ * phi_dot - NK * phi
                       - NM * sign - NG * sin(phi);
        double u_hat = (-f_hat - p_hat + phi_ddot_d - LAM * e_dot) / NH;
        double gain = (ETA + fabs(p_hat) + BOUND_SUM) / NH;
        double sat = s / LAYER < -1 ? -1 : (s / LAYER > 1 ? 1 : s / LAYER);
        double u = u_hat - gain * sat;
        double rate = GAMMA * s * period;
        P[r] = fmin(fmax(P[r] + rate * (1.0 - wgt), -PROJ), PROJ);
        P[r + 1] = fmin(fmax(P[r + 1] + rate * wgt, -PROJ), PROJ);
        for (int i = 0; i < 10; ++i) {
            double ts = t + i * dt;
            double k1x = phi_dot, k1v = accel(ts, phi, phi_dot, u);
            double k2x = phi_dot + 0.5 * dt * k1v;
            double k2v = accel(ts + 0.5 * dt, phi + 0.5 * dt * k1x, k2x, u);
            double k3x = phi_dot + 0.5 * dt * k2v;
            double k3v = accel(ts + 0.5 * dt, phi + 0.5 * dt * k2x, k3x, u);
            double k4x = phi_dot + dt * k3v;
            double k4v = accel(ts + dt, phi + dt * k3x, k4x, u);
            phi += dt / 6 * (k1x + 2 * k2x + 2 * k3x + k4x);
            phi_dot += dt / 6 * (k1v + 2 * k2v + 2 * k3v + k4v);
        }
    }
    clock_gettime(CLOCK_MONOTONIC, &end);
    double seconds = (end.tv_sec - start.tv_sec) + 1e-9 * (end.tv_nsec - start.tv_nsec);
    printf("%.9f %.17g %.17g\n", seconds, phi, phi_dot);
    return 0;
}
"""


def _coefficients(p) -> tuple[float, ...]:
    return (p.k * p.d / (2 * p.I), p.zeta / p.I, p.k * p.d ** 2 / (2 * p.I), p.mu / p.I,
            p.m * p.g * p.D / (2 * p.I), p.a ** 2 + p.b ** 2, 2 * p.a * p.b, p.a - p.b, p.omega)


def build_c_loop(directory: Path) -> Path:
    """Compile the plain-C closed loop with this bench's plant, controller and disturbance."""
    constants = dict(zip(("H", "CZ", "CK", "CM", "CG", "AB2", "AB", "AMB", "W"), _coefficients(PLANT)))
    constants.update(zip(("NH", "NZ", "NK", "NM", "NG", "NAB2", "NAB", "NAMB", "NW"), _coefficients(NOMINAL)))
    constants.update(zip(("BIAS", "AMP", "FREQ", "PHASE"), DISTURBANCE.terms()))
    constants.update(LAM=CONFIG.surface_slope, ETA=CONFIG.reaching_rate, GAMMA=CONFIG.adaptation_rate,
                     LAYER=CONFIG.boundary_layer, PROJ=CONFIG.projection_bound,
                     BOUND_SUM=CONFIG.disturbance_bound + CONFIG.uncertainty_bound)
    defines = "".join(f"#define {name} ({value!r})\n" for name, value in constants.items())
    source = defines + C_LOOP.replace("CENTRES_LIST", ", ".join(repr(float(c)) for c in CONFIG.centres))
    (directory / "loop.c").write_text(source)
    binary = directory / "loop"
    subprocess.run(["gcc", "-O2", "-o", str(binary), str(directory / "loop.c"), "-lm"], check=True)
    return binary


def c_loop_seconds(binary: Path, steps: int) -> float:
    """Wall time [s] of `steps` closed-loop steps of the C loop (timed inside the program)."""
    output = subprocess.run([str(binary), str(steps)], check=True, capture_output=True, text=True).stdout
    return float(output.split()[0])


def simulate_seconds(duration: float, out: Path) -> float:
    """Wall time [s] of the `simulate` command for `duration` simulated seconds, with its bag."""
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pendulum_experiment.simulate_cli", "--scenario", "generic_orbit",
                    "--duration", str(duration), "--out", str(out), "--quiet"], check=True, cwd=ROOT)
    return time.perf_counter() - start


def in_process_seconds(duration: float, out: Path) -> tuple[float, float]:
    """(closed loop, bag) wall time [s] of a generic_orbit run of `duration` s in this process."""
    from pendulum_experiment.closed_loop import simulate
    from pendulum_experiment.offline_bag import write_offline_run
    from pendulum_experiment.scenario import load_scenario

    scenario = load_scenario("generic_orbit")
    start = time.perf_counter()
    result = simulate(scenario, duration)
    middle = time.perf_counter()
    write_offline_run(result, out / "run.mcap")
    return middle - start, time.perf_counter() - middle


def window_encodings(repeats: int) -> dict[str, float]:
    """Median seconds to encode one 2001-point window: codec.encode_window, codec.window_rows per
    window (50 at once), rclpy message building and serialize_message."""
    from rclpy.serialization import serialize_message
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    points = 2001
    offsets = [j * 1_000_000 for j in range(points)]
    t = np.arange(points) * 1e-3
    phi, phi_dot, phi_ddot = 2.3 * np.sin(2 * math.pi * t), 14.45 * np.cos(2 * math.pi * t), -90.8 * np.sin(
        2 * math.pi * t)
    lists = phi.tolist(), phi_dot.tolist(), phi_ddot.tolist()
    batch = 50
    samples: dict[str, list[float]] = {"encode_window": [], "window_rows": [], "rclpy build": [],
                                       "rclpy serialize": []}
    for _ in range(repeats):
        start = time.perf_counter()
        fast = codec.encode_window(0, "pendulum", offsets, *lists)
        samples["encode_window"].append(time.perf_counter() - start)
        start = time.perf_counter()
        rows = codec.window_rows(np.zeros(batch, dtype=np.int64), "pendulum", offsets,
                               *(np.tile(column, (batch, 1)) for column in (phi, phi_dot, phi_ddot)))
        samples["window_rows"].append((time.perf_counter() - start) / batch)
        start = time.perf_counter()
        message = JointTrajectory()
        message.joint_names = ["pendulum"]
        built = []
        for j in range(points):
            point = JointTrajectoryPoint()
            point.positions = [lists[0][j]]
            point.velocities = [lists[1][j]]
            point.accelerations = [lists[2][j]]
            point.time_from_start.sec, point.time_from_start.nanosec = divmod(offsets[j], 1_000_000_000)
            built.append(point)
        message.points = built
        samples["rclpy build"].append(time.perf_counter() - start)
        start = time.perf_counter()
        serialized = serialize_message(message)
        samples["rclpy serialize"].append(time.perf_counter() - start)
    decoded = codec.decode_window(serialized)  # rclpy's padding is not zeroed: compare values
    assert rows[0].tobytes() == fast and decoded.phi == tuple(lists[0]), "the encoders disagree"
    return {name: statistics.median(values) for name, values in samples.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--short", type=float, default=2.0, help="short run [simulated s]")
    parser.add_argument("--long", type=float, default=20.0, help="long run [simulated s]")
    args = parser.parse_args(argv)
    span = args.long - args.short
    work = Path(tempfile.mkdtemp(prefix="bench_offline_"))
    try:
        binary = build_c_loop(work)
        runs: dict[str, list[float]] = {name: [] for name in (
            "simulate short", "simulate long", "loop short", "loop long", "bag short", "bag long",
            "c short", "c long")}
        for _ in range(args.repeats):  # interleaved, so that the machine's load hits all alike
            for length, duration in (("short", args.short), ("long", args.long)):
                runs[f"simulate {length}"].append(simulate_seconds(duration, work / "cli"))
                loop, bag = in_process_seconds(duration, work)
                runs[f"loop {length}"].append(loop)
                runs[f"bag {length}"].append(bag)
                runs[f"c {length}"].append(c_loop_seconds(binary, round(duration * 1000)))
        median = {name: statistics.median(values) for name, values in runs.items()}

        def per_second(name: str) -> float:  # marginal ms of wall per simulated second
            return 1e3 * (median[f"{name} long"] - median[f"{name} short"]) / span

        command, loop, bag, c = (per_second(name) for name in ("simulate", "loop", "bag", "c"))
        print(f"offline generic_orbit, marginal wall per simulated second ({args.long:g} s run - "
              f"{args.short:g} s run), medians of {args.repeats} interleaved repeats")
        print(f"  simulate command (csv, json, bag) {command:9.2f} ms/s   (target <= 40)")
        print(f"    closed loop (in process)        {loop:9.2f} ms/s")
        print(f"    bag write_offline_run           {bag:9.2f} ms/s")
        print(f"  plain C loop, gcc -O2             {c:9.3f} ms/s")
        print(f"  ratio C / simulate                {c / command:9.4f}")
        print(f"  ratio C / closed loop             {c / loop:9.4f}")
        print()
        encodings = window_encodings(args.repeats)
        print(f"one 2001-point reference window, median of {args.repeats}")
        for name, seconds in encodings.items():
            print(f"  {name:18s} {1e3 * seconds:9.3f} ms")
        rclpy = encodings["rclpy build"] + encodings["rclpy serialize"]
        print(f"  ratio rclpy (build + serialize) / encode_window  {rclpy / encodings['encode_window']:7.1f}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
