"""What an offline run costs, beside the machine's floor measured in the same run.

    python bench/offline.py [--repeats 5] [--short 2] [--long 20]

1. `simulate --scenario generic_orbit` (the command, with its trajectory.csv, metrics.json and
   run.mcap) in milliseconds of wall time per simulated second: the marginal cost, (long run -
   short run) / (long - short) seconds, so that start-up and imports cancel out; medians of
   `repeats` runs of each, interleaved, and the spread of each length's runs (a fresh process per
   run is what a loaded machine disturbs most). Beside it the same split in one process: the
   closed loop (`closed_loop.simulate`), trajectory.csv (`write_trajectory`) and the bag
   (`write_offline_run`).
2. The same closed loop as a plain C loop (Eq. (1) by RK4 with 10 substeps, the AFSMC law with
   its fuzzy term at 1 kHz, the generic orbit: the arithmetic of bench/core.py's bare loop),
   compiled here with gcc -O2, and the ratio C / simulate (1 would be the machine's floor).
3. The bag writer per message, the long run's bag: `Ros2McapWriter.write_batch` (whole records
   appended to mcap's open chunk) against the same batches written by `write` one message at a
   time (mcap's public `Writer.add_message`, the path of a Writer without the chunk internals,
   and the recorder's); test_bag_format holds the two files equal.

The CDR encoders beside rclpy and rosbags: bench/codec.py.
Targets (issue of the offline path): simulate at most 40 ms per simulated second.
"""

from __future__ import annotations

import argparse
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from core import CONFIG, DISTURBANCE, NOMINAL, PLANT  # noqa: E402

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


def simulate_seconds(duration: float, out: Path) -> tuple[float, float]:
    """(wall, CPU: user + system) time [s] of the `simulate` command for `duration` simulated
    seconds, with its bag. CPU time is what a loaded machine disturbs least."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "pendulum_experiment.simulate_cli", "--scenario", "generic_orbit",
                    "--duration", str(duration), "--out", str(out), "--quiet"], check=True, cwd=ROOT)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def in_process_seconds(duration: float, out: Path) -> tuple[float, float, float]:
    """(closed loop, trajectory.csv, bag) wall time [s] of a generic_orbit run of `duration` s
    in this process."""
    from pendulum_experiment.closed_loop import simulate, write_trajectory
    from pendulum_experiment.offline_bag import write_offline_run
    from pendulum_experiment.scenario import load_scenario

    scenario = load_scenario("generic_orbit")
    start = time.perf_counter()
    result = simulate(scenario, duration)
    looped = time.perf_counter()
    write_trajectory(out / "trajectory.csv", result.data)
    written = time.perf_counter()
    write_offline_run(result, out / "run.mcap")
    return looped - start, written - looped, time.perf_counter() - written


def writer_seconds(duration: float, out: Path, repeats: int) -> dict[str, float]:
    """Median seconds per message of a generic_orbit run's bag (encoding included) written by
    write_batch in bulk and by write one message at a time (write_batch without mcap's chunk
    internals), interleaved."""
    import pendulum_bag.mcap_writer as mcap_writer
    from pendulum_experiment.closed_loop import simulate
    from pendulum_experiment.offline_bag import write_offline_run
    from pendulum_experiment.scenario import load_scenario

    result = simulate(load_scenario("generic_orbit"), duration)
    bulk = mcap_writer._open_chunk
    samples: dict[str, list[float]] = {"write_batch": [], "write": []}
    try:
        for _ in range(repeats):
            for name, internals in (("write_batch", bulk), ("write", lambda writer: None)):
                mcap_writer._open_chunk = internals
                start = time.perf_counter()
                counts = write_offline_run(result, out / "writer.mcap")
                samples[name].append(time.perf_counter() - start)
    finally:
        mcap_writer._open_chunk = bulk
    messages = sum(counts.values())
    return {name: statistics.median(values) / messages for name, values in samples.items()}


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
        parts = ("simulate", "simulate cpu", "loop", "csv", "bag", "c")
        runs: dict[str, list[float]] = {f"{name} {length}": []
                                        for name in parts for length in ("short", "long")}
        for _ in range(args.repeats):  # interleaved, so that the machine's load hits all alike
            for length, duration in (("short", args.short), ("long", args.long)):
                wall, cpu = simulate_seconds(duration, work / "cli")
                runs[f"simulate {length}"].append(wall)
                runs[f"simulate cpu {length}"].append(cpu)
                for name, seconds in zip(("loop", "csv", "bag"), in_process_seconds(duration, work)):
                    runs[f"{name} {length}"].append(seconds)
                runs[f"c {length}"].append(c_loop_seconds(binary, round(duration * 1000)))
        median = {name: statistics.median(values) for name, values in runs.items()}

        def per_second(name: str) -> float:  # marginal ms of wall per simulated second
            return 1e3 * (median[f"{name} long"] - median[f"{name} short"]) / span

        command, command_cpu, loop, csv, bag, c = (per_second(name) for name in parts)
        print(f"offline generic_orbit, marginal wall per simulated second ({args.long:g} s run - "
              f"{args.short:g} s run), medians of {args.repeats} interleaved repeats")
        print(f"  simulate command (csv, json, bag) {command:9.2f} ms/s   (target <= 40)")
        print(f"    its CPU time (user + system)    {command_cpu:9.2f} ms/s")
        for length, duration in (("short", args.short), ("long", args.long)):  # the spread: noise
            walls = [1e3 * wall for wall in runs[f"simulate {length}"]]
            print(f"    its {duration:g} s runs, wall min / max {min(walls):7.0f} / {max(walls):.0f} ms")
        print(f"    closed loop (in process)        {loop:9.2f} ms/s")
        print(f"    trajectory.csv                  {csv:9.2f} ms/s")
        print(f"    bag write_offline_run           {bag:9.2f} ms/s")
        print(f"  plain C loop, gcc -O2             {c:9.3f} ms/s")
        print(f"  ratio C / simulate                {c / command:9.4f}")
        print(f"  ratio C / closed loop             {c / loop:9.4f}")
        print()
        writer = writer_seconds(args.long, work, args.repeats)
        print(f"the {args.long:g} s run's bag per message (encoding included), medians of {args.repeats}")
        print(f"  write_batch (records in bulk)     {1e6 * writer['write_batch']:9.2f} us")
        print(f"  write (mcap add_message, public)  {1e6 * writer['write']:9.2f} us")
        print(f"  ratio write / write_batch         {writer['write'] / writer['write_batch']:9.1f}")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
