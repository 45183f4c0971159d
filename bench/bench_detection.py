"""Detection on rendered frames (photopose_mocks.render): centre error, decode rate, lost
targets (fully visible, not found) and wrong IDs over many random poses with occluders, glints
and cable ties; and the same on the shared samples. Prints tables.

Usage: bench_detection.py [--frames N] [--first-seed S] [--bits N] [--field-codes]
[--render KEY=VALUE ...]; row k renders seeds S + 1000 k onwards (defaults 1000 and 0). The
detector's rules were made looking at seeds 0-2999; other seeds (e.g. --first-seed 10000) check
that they hold beyond them. --field-codes gives the detector each frame's field codes
(known_codes), as `photopose detect --field` does. --render sets a renderer option
(RenderOptions) for every row, e.g. peak=0.15 for dim frames or clutter=12."""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import photopose  # noqa: E402
from detection_truth import ROWS, evaluate_rendered, match  # noqa: E402
from photopose.imageio import read_image  # noqa: E402
from photopose.io import read_field  # noqa: E402


def samples_table() -> None:
    from conftest import SAMPLES

    if not (SAMPLES / "truth.json").is_file():
        print(f"shared samples not found at {SAMPLES}")
        return
    truth = json.loads((SAMPLES / "truth.json").read_text())
    print(f"\nshared samples ({SAMPLES})")
    print(f"{'frame':<12} {'method':<14} {'targets':>7} {'found':>6} {'rms px':>8} {'max px':>7} {'coded':>6} {'decoded':>8} {'wrong':>6}")
    codes = read_field(SAMPLES / "field.csv").codes(truth["bits"])
    for label, method, known in (("centroid", "centroid", None), ("ellipse", "ellipse", None), ("centroid+field", "centroid", codes)):
        for frame in truth["images"]:
            image = read_image(SAMPLES / frame["image"])
            det = photopose.detect(image, bits=truth["bits"], centre_method=method, known_codes=known)
            m = match(det, frame["targets"], image.shape)
            e = np.hypot(*m.errors.T)
            print(f"{frame['image']:<12} {label:<14} {len(frame['targets']):>7} {len(m.errors):>6} {np.sqrt((e**2).mean()):8.4f} "
                  f"{e.max():7.4f} {m.n_coded:>6} {m.n_decoded:>8} {len(m.wrong_ids):>6}")


ROW_OPTIONS = sorted({key for _, opts in ROWS for key in opts})  # what the rows vary


def rendered_table(frames: int, first_seed: int = 0, field_codes: bool = False, bits: int = 14, render: dict | None = None) -> int:
    render = render or {}
    extra = "".join(f", {k}={v!r}" for k, v in render.items() if k != "bit_depth")
    print(f"\nrendered frames: sample-like field, codes of N = {bits} sectors, random pose, blur σ 0.6–0.9 px, "
          f"{render.get('bit_depth', 8)}-bit pixels{extra} ({frames} frames per row, "
          f"seeds from {first_seed} + 1000 × row{', the field codes given' if field_codes else ''})")
    print(f"{'overlays':<36} {'rms px':>8} {'p99 px':>7} {'decoded (r≥4px)':>16} {'unread':>6} {'lost':>5} {'wrong IDs':>9} {'false pos':>9} {'detect ms':>9}")
    status = 0
    for k, (name, opts) in enumerate(ROWS):
        t0 = time.perf_counter()
        first = first_seed + 1000 * k
        s = evaluate_rendered(range(first, first + frames), bits=bits, field_codes=field_codes, **render, **opts)
        e = np.hypot(*np.vstack(s.errors).T)
        print(f"{name:<36} {s.rms_px:8.4f} {np.percentile(e, 99):7.4f} {s.n_decoded:>7}/{s.n_coded:<8} {len(s.unread):>6} {s.n_lost:>5} {len(s.wrong_ids):>9} "
              f"{len(s.false_positives):>9} {np.median(s.detect_ms):9.1f}   ({time.perf_counter() - t0:.0f} s)")
        for w in s.wrong_ids[:5]:
            print(f"   wrong ID: frame seed {w[0]}, true {w[1]}, reported {w[2]}")
        for f in s.false_positives[:5]:
            print(f"   false positive: frame seed {f[0]} at ({f[1]:.1f}, {f[2]:.1f}), id {f[3]}")
        status |= bool(s.wrong_ids)
    return status


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--first-seed", type=int, default=0)
    ap.add_argument("--field-codes", action="store_true", help="give the detector each frame's field codes")
    ap.add_argument("--bits", type=int, default=14, help="code sectors N of the rendered fields (even, 8–20)")
    ap.add_argument("--render", action="append", default=[], metavar="KEY=VALUE",
                    help="a renderer option for every row (a RenderOptions field; repeatable)")
    args = ap.parse_args()
    if args.frames < 1:
        ap.error(f"--frames must be ≥ 1, got {args.frames}")
    try:
        from photopose_mocks.render import RenderOptions
    except ImportError:
        RenderOptions = None
    render = parse_render_options(ap, args.render, RenderOptions) if args.render else {}
    samples_table()
    if RenderOptions is None:
        print("renderer (photopose_mocks.render) not available: rendered-frame rows skipped")
        return 0
    return rendered_table(args.frames, args.first_seed, args.field_codes, args.bits, render)


def parse_render_options(ap: argparse.ArgumentParser, items: list[str], options_type) -> dict:
    """KEY=VALUE strings → renderer options, checked before any frame is rendered (exit 2)."""
    if options_type is None:
        ap.error("--render: the renderer (photopose_mocks.render) is not available")
    fields = {f.name for f in dataclasses.fields(options_type)}
    render = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or key not in fields:
            ap.error(f"--render {item!r}: expected KEY=VALUE with KEY one of {', '.join(sorted(fields - set(ROW_OPTIONS)))}")
        if key in ROW_OPTIONS:
            ap.error(f"--render {item!r}: {key} is what the rows vary ({', '.join(ROW_OPTIONS)})")
        try:
            render[key] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            ap.error(f"--render {item!r}: {text!r} is not a number, tuple or boolean")
    try:
        options_type(**render).check()
    except (TypeError, ValueError) as e:
        ap.error(f"--render: {e}")
    return render


if __name__ == "__main__":
    sys.exit(main())
