"""fivebar-robustness: success maps of the Sec. 4.1 roll (passes phi_G 90 deg and lands within the limits).

Maps (each a PNG heatmap with the paper's point marked, plus a CSV of its cells): kappa x initial rate;
plant mass scale x length scale (the controller keeps Table 1's model); latency x sensor noise;
floor friction x kappa (MuJoCo plant by default). Also a seeded random sample of plants inside the
+-10 % mismatch box around the paper's point, whose success fraction is printed.

Success: phi_G passes 90 deg, the robot lands, the law's commanded torque never exceeds the limit
(a saturated run fails), no slip or lift-off, the active mode matrix's condition number <= 200.
Runs go over a local process pool, or a Dask cluster with --cluster tcp://host:port (the same runs,
the same results). Angles on the command line are degrees (flags say _deg); results are SI.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

from fivebar_ros.planning import robustness as rb
from fivebar_ros.cli.common import run_cli
from fivebar_ros.errors import ConfigError

MAP_BUILDERS = ("kappa", "mismatch", "sensing", "friction")


def _maps(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [n for n in names if n not in (*MAP_BUILDERS, "sample")]
    if bad or not names:
        raise argparse.ArgumentTypeError(f"{text!r}: maps are a comma-separated subset of "
                                         f"{','.join((*MAP_BUILDERS, 'sample'))}")
    return names


def _vary(text: str) -> list[str]:
    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names or any(n not in rb.SAMPLE_PARAMETERS for n in names):
        raise argparse.ArgumentTypeError(f"{text!r}: a comma-separated subset of {','.join(rb.SAMPLE_PARAMETERS)}")
    return names


def _count(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1")
    return v


#: the stored plans' simulation (fivebar_ros.planning.planner's defaults): 1 kHz, mu 0.6, 3 s
PLAN_RATE_HZ = 1000.0
PLAN_MU = 0.6
PLAN_DURATION = 3.0


def build_parser() -> argparse.ArgumentParser:
    """The CLI's flags."""
    p = argparse.ArgumentParser(prog="fivebar-robustness",
                                description="Success maps of the Sec. 4.1 roll (passes phi_G = 90 deg and lands within the\n"
                                            "limits, no saturation, slip or lift-off, cond <= 200): kappa x initial rate,\n"
                                            "plant mass x length scale, latency x sensor noise, friction x kappa, and a\n"
                                            "seeded +-10 % mismatch sample; PNG and CSV per map. Angles in deg (_deg).",
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--maps", type=_maps, default=",".join((*MAP_BUILDERS, "sample")),
                   help="comma-separated maps to run (default %(default)s)")
    p.add_argument("--n", type=_count, default=9, help="cells per axis of each map (default %(default)s)")
    p.add_argument("--samples", type=_count, default=48,
                   help="plants in the random +-10 %% mismatch sample (default %(default)s)")
    p.add_argument("--sample-vary", type=_vary, default=",".join(rb.SAMPLE_PARAMETERS),
                   help="link parameters the random sample perturbs, comma-separated (default %(default)s)")
    p.add_argument("--plan-cases", default="",
                   help="also the +-10 %% mismatch sample around the stored plans of these cases, comma-separated "
                        "(e.g. A,B,C,D; fivebar-plan's config/plans.yaml, at 1 kHz; default none)")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise and the mismatch sample (default %(default)s)")
    p.add_argument("--friction-plant", choices=rb.PLANTS, default="mujoco",
                   help="plant of the friction map: mujoco simulates slip, pinocchio only flags it "
                        "(default %(default)s)")
    p.add_argument("--mu-min", type=float, default=0.1, help="lowest floor friction of the friction map (default %(default)s)")
    p.add_argument("--latency-max-ms", type=float, default=20.0, help="largest latency, ms (default %(default)s)")
    p.add_argument("--sigma-q-max-deg", type=float, default=0.5,
                   help=f"largest angle noise sigma, deg; rate noise is {rb.NOISE_RATE_RATIO:g}/s times it "
                        "(default %(default)s)")
    p.add_argument("--workers", type=_count, default=os.cpu_count() or 1,
                   help="local processes (ignored with --cluster) (default %(default)s)")
    p.add_argument("--cluster", default=None,
                   help="Dask scheduler address tcp://host:port; default %(default)s: a local process pool")
    p.add_argument("--out", default="robustness", help="output directory for PNGs and CSVs (default %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no tqdm progress bar (default %(default)s)")
    g = p.add_argument_group("success over an uncertainty set (instead of the maps)",
                             "--uncertainty FILE: per law (the paper's law, the stored plans, and the plans with "
                             "feedback when the control layer has it), per case A-D and the full turn, the success "
                             "fraction over --samples plants of the set drawn with --seed (the controller on the "
                             "nominal model): summary.json (runs, successes, Wilson 95 % lower bound, outcomes by "
                             "reason and by the step where each run first failed) and a PNG per law of success against each uncertainty dimension in --out.")
    g.add_argument("--uncertainty", default=None, help="uncertainty file (config/uncertainty.yaml format)")
    g.add_argument("--set", default="realistic", help="the set of the file (default %(default)s)")
    g.add_argument("--laws", default="paper,plans,plans_feedback",
                   help="comma-separated laws of " + ",".join(rb.SET_LAWS) + " (plans_feedback is left out "
                        "when the control layer has no tracking option) (default %(default)s)")
    g.add_argument("--cases", default=",".join(rb.SET_CASES), help="comma-separated cases (default %(default)s)")
    g.add_argument("--plant", choices=rb.PLANTS, default="pinocchio",
                   help="pinocchio: the pinned pivot (slip flagged); mujoco: floor contact (default %(default)s)")
    g.add_argument("--plans-file", default="",
                   help="plans file of the plan laws, each plan run with the limits it was made for, e.g. the "
                        "plans made for the set (fivebar-plan --ensemble) (default: the package's plans.yaml)")
    g.add_argument("--latency", action="store_true",
                   help="pinned plant: apply each plant's sensor and command latencies and their jitter (the law "
                        "reads a delayed state, the joints get a delayed command; the mock driver's delays) "
                        "(default: off, the law reads the true state at once)")
    g.add_argument("--friction-limit", type=float, default=0.0,
                   help="the controller's floor guard over every law (control/floor_guard.py): the largest "
                        "|F_t|/F_n the law may ask in its model, e.g. 0.4 for the realistic set's floors of "
                        "0.45-0.8 (default %(default)s: off)")
    g.add_argument("--landing-horizon", type=float, default=0.0, metavar="S",
                   help="with --friction-limit: within S s of the predicted landing the torque also keeps the floor "
                        "on the next pivot after the impact (control/landing_guard.py), e.g. 0.01 (default "
                        "%(default)s: off)")
    g.add_argument("--identified-gain-error", type=float, default=None, metavar="FRACTION",
                   help="the motors' torque gains identified to within FRACTION (fivebar-identify, written to "
                        "the driver's torque_gain; e.g. 0.005): the driver divides each command by its identified "
                        "gain and every law's clamp is 6 N m x (1 - FRACTION) (default: no gain known, each motor "
                        "applies its sample's gain times the torque sent)")
    return p


def _set_laws(text: str) -> list[str]:
    """The laws asked for, ``plans_feedback`` only when the control layer offers tracking (else said)."""
    laws = [x.strip() for x in text.split(",") if x.strip()]
    if "plans_feedback" in laws and not rb.tracking_available():
        print("note: the control layer has no tracking option: 'plans_feedback' is not measured")
        laws.remove("plans_feedback")
    return laws


def run_set(args: argparse.Namespace) -> int:
    """``--uncertainty``: the success measurement over the set (see the flag group's help)."""
    cases = [c.strip() for c in args.cases.split(",") if c.strip()]
    runs = rb.sample_runs(str(args.uncertainty), args.set, args.samples, args.seed, _set_laws(args.laws), cases,
                          args.plant, args.plans_file, args.latency, args.friction_limit,
                          args.identified_gain_error, args.landing_horizon)  # a bad file or flag fails here
    out = Path(args.out)
    t0 = time.perf_counter()
    where = args.cluster or f"local process pool ({args.workers} workers)"
    with rb.open_executor(args.cluster, args.workers) as ex:
        results = list(rb.progress_map(rb.run_sample, runs, ex, not args.no_progress, "set"))
    out.mkdir(parents=True, exist_ok=True)
    summary = {
        "command": "fivebar-robustness " + " ".join(sys.argv[1:]) if sys.argv[1:] else "fivebar-robustness",
        "uncertainty": str(args.uncertainty), "set": args.set, "seed": args.seed, "samples": args.samples,
        "plant": args.plant, "controller_model": "nominal (config/robot.yaml)",
        "plans_file": args.plans_file or "config/plans.yaml (the package's)",
        "success": "every step landed on the next case's pivot (no slip, lift-off, fall-back, other vertex, "
                   f"impact slip), no singular step, applied motor torque (sent x gain) <= {rb.SET_TORQUE_LIMIT} "
                   "N m at every tick; clamping allowed",
        "offline_plant_errors": "links, motor torque gains, joint friction, floor mu"
                                + (", sensor and command latencies with their jitter" if args.latency else "")
                                + " (no estimator offline: encoder offsets, gyro errors and noise"
                                + ("" if args.latency else " and latencies") + " act only in the mock driver)",
        "latency": bool(args.latency),
        "friction_limit": float(args.friction_limit),
        "identified_gain_error": args.identified_gain_error,
        "landing_horizon": float(args.landing_horizon),
        "laws": rb.summarize_set(results),
        "dimension_effects": {law: {case: dict(rb.dimension_effects(results, law, case)[:6]) for case in cases}
                              for law in sorted({r.run.law for r in results})},
        "wall_time_s": round(time.perf_counter() - t0, 1), "where": where,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    rb.write_set_results(results, str(out / "runs.csv"))
    for law in sorted({r.run.law for r in results}):
        rb.plot_set_dimensions(results, law, str(out / f"dimensions_{law}.png"))
    for law, per_case in summary["laws"].items():
        for case, f in per_case.items():
            print(f"{law:>15} {case:>5}: {f['successes']:3d}/{f['runs']:<3d} = {f['fraction']:.3f} "
                  f"(Wilson 95 % lower {f['wilson_lower_95']:.3f}) outcomes {f['outcomes']}")
            if case == "turn" and f["first_failures"]:
                print(f"{'':>23}first failures {f['first_failures']}")
    print(f"-> {out / 'summary.json'} ({summary['wall_time_s']} s, {where})")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code (2 on a bad flag or configuration)."""
    args = build_parser().parse_args(argv)

    def run() -> int:
        if args.uncertainty is not None:
            return run_set(args)
        for name in ("mu_min", "latency_max_ms", "sigma_q_max_deg"):
            v = getattr(args, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"--{name.replace('_', '-')}={v!r} must be a finite number >= 0")
        if not 0 < args.mu_min <= 1.0:
            raise ConfigError(f"--mu-min={args.mu_min!r} must be in (0, 1]")
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        builders = {
            "kappa": lambda: rb.kappa_map(args.n),
            "mismatch": lambda: rb.mismatch_map(args.n),
            "sensing": lambda: rb.sensing_map(args.n, (0.0, args.latency_max_ms), (0.0, args.sigma_q_max_deg),
                                              seed=args.seed),
            "friction": lambda: rb.friction_map(args.n, (args.mu_min, 1.0), plant=args.friction_plant),
        }
        progress = not args.no_progress
        where = args.cluster or f"local process pool ({args.workers} workers)"
        with rb.open_executor(args.cluster, args.workers) as ex:
            for name in args.maps:
                t0 = time.perf_counter()
                if name == "sample":
                    specs = rb.mismatch_sample(args.samples, seed=args.seed, vary=tuple(args.sample_vary))
                    results = rb.run_specs(specs, ex, progress, desc="sample")
                    full = tuple(args.sample_vary) == rb.SAMPLE_PARAMETERS
                    path = out / ("mismatch_sample.png" if full else f"mismatch_sample_{'_'.join(args.sample_vary)}.png")
                    rb.plot_sample(specs, results, str(path), vary=tuple(args.sample_vary))
                    frac = rb.success_fraction(results)
                    counts = {o: sum(r.outcome == o for r in results) for o in rb.OUTCOMES}
                    print(f"mismatch sample ({','.join(args.sample_vary)} per link): success fraction in the "
                          f"+-{100 * rb.MISMATCH_BOX:.0f} % box around the paper's point: {frac:.3f} "
                          f"({sum(r.success for r in results)}/{len(results)}; passed and landed, saturation "
                          f"allowed: {rb.landed_fraction(results):.3f}); outcomes "
                          f"{ {k: v for k, v in counts.items() if v} } ({time.perf_counter() - t0:.1f} s, {where}) "
                          f"-> {path}")
                    continue
                m = rb.run_map(builders[name](), ex, progress)
                rb.plot_map(m, str(out / f"{name}.png"))
                rb.write_map_csv(m, str(out / f"{name}.csv"))
                paper = [r for k, r in enumerate(m.results) if _is_paper(m, k)]
                print(f"{name}: success {rb.success_fraction(m.results):.3f} of {len(m.results)} runs "
                      f"(passed and landed, saturation allowed: {rb.landed_fraction(m.results):.3f})"
                      f"{'' if not paper else f', paper point: {paper[0].outcome}'}"
                      f" ({time.perf_counter() - t0:.1f} s, {where}) -> {out / (name + '.png')}")
            for case in [c.strip() for c in args.plan_cases.split(",") if c.strip()]:
                # the margin around a plan: the same seeded +-10 % plants, the plan's law at its rate
                base = rb.RunSpec(case=case, plan=True, rate_hz=PLAN_RATE_HZ, mu=PLAN_MU, duration=PLAN_DURATION)
                specs = rb.mismatch_sample(args.samples, seed=args.seed, vary=tuple(args.sample_vary), base=base)
                results = rb.run_specs(specs, ex, progress, desc=f"plan {case}")
                path = out / f"plan_{case}_sample.png"
                rb.plot_sample(specs, results, str(path), vary=tuple(args.sample_vary))
                counts = {o: sum(r.outcome == o for r in results) for o in rb.OUTCOMES}
                print(f"plan of case {case}: success fraction in the +-{100 * rb.MISMATCH_BOX:.0f} % box: "
                      f"{rb.success_fraction(results):.3f} ({sum(r.success for r in results)}/{len(results)}); "
                      f"outcomes { {k: v for k, v in counts.items() if v} } -> {path}")
        return 0

    return run_cli(run)


def _is_paper(m: rb.MapSpec, idx: int) -> bool:
    """Whether cell ``idx`` of the map is at the paper's point (if the grid contains it)."""
    i, j = divmod(idx, len(m.x))
    return math.isclose(m.x[j], m.paper[0], abs_tol=1e-9) and math.isclose(m.y[i], m.paper[1], abs_tol=1e-9)


if __name__ == "__main__":
    sys.exit(main())
