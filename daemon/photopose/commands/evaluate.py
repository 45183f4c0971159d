"""`photopose evaluate MEASURED REFERENCE [--out report.html]`: measured end poses against the
tracker's reference, in the layout of the seed's Table 1, with repeatability (Eq. 17) and
plots (docs/handeye.md for the file format)."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="accuracy report: measured end poses against the tracker's reference")
    p.add_argument("measured", metavar="MEASURED", help="name,x,y,z,omega,phi,kappa per frame (a name repeats for repeated frames)")
    p.add_argument("reference", metavar="REFERENCE", help="name,x,y,z,omega,phi,kappa, one row per pose (the tracker's)")
    p.add_argument("--out", metavar="report.html", help="write a self-contained HTML report (table and plots)")
    p.add_argument("--tol-mm", type=float, metavar="MM", help="position tolerance shown in the report")
    p.add_argument("--tol-deg", type=float, metavar="DEG", help="attitude tolerance shown in the report")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    import os

    from photopose import evaluate as ev
    from photopose.cli import emit
    from photopose.errors import InputError
    from photopose.io import atomic_write

    for name in ("tol_mm", "tol_deg"):
        v = getattr(args, name)
        if v is not None and not v > 0:
            raise InputError(None, f"--{name.replace('_', '-')} must be > 0, got {v}")
    if args.out and not os.path.isdir(os.path.dirname(os.path.abspath(args.out))):
        raise InputError(args.out, "output directory does not exist")
    measured = ev.read_poses(args.measured, unique=False)
    reference = ev.read_poses(args.reference, unique=True)
    results, missing = ev.evaluate(measured, reference, args.measured)
    s = ev.summary(results)
    if args.out:
        text = ev.html_report(results, missing, args.measured, args.reference, args.tol_mm, args.tol_deg)
        with atomic_write(args.out) as f:
            f.write(text)
    data = {"poses": [r.to_json() for r in results], "summary": s, "not_measured": missing, "report": args.out}
    head = f"  {'pose':<14} {'':<10}" + "".join(f"{a + ' (' + u + ')':>13}" for a, u in zip(ev.AXES, ev.UNITS))
    lines = [f"{args.measured} vs. {args.reference}: {s['n_poses']} pose(s), {s['n_frames']} frame(s)", head]
    for r in results:
        for label, v in (("reference", r.reference), ("measured", r.measured), ("error", r.error)):
            lines.append(f"  {r.name if label == 'reference' else '':<14} {label:<10}" + "".join(f"{f.format(x):>13}" for f, x in zip(ev._FMT, v)))
        if r.repeatability is not None:
            lines.append(f"  {'':<14} {'σ (Eq.17)':<10}" + "".join(f"{f.format(x):>13}" for f, x in zip(ev._FMT, r.repeatability)))
    lines.append(f"  {'RMS error':<25}" + "".join(f"{f.format(x):>13}" for f, x in zip(ev._FMT, s["rms_error"])))
    lines.append(f"  position error RMS {s['rms_distance_mm']:.4f} mm (max {s['max_distance_mm']:.4f}), "
                 f"attitude error RMS {s['rms_angle_deg']:.5f} deg (max {s['max_angle_deg']:.5f})")
    if missing:
        lines.append(f"  reference poses not measured: {', '.join(missing)}")
    if args.out:
        lines.append(f"  report: {args.out}")
    emit(args, data, "\n".join(lines))
    return 0
