"""Console scripts. Each ``main_*`` only parses arguments and calls the ``renderer`` API.

Exit codes, the same for every command: 0 success, 1 failure (bad input, failed job,
interrupted), 2 usage error. Failures print one line on stderr, never a traceback
(set RENDERER_DEBUG=1 to see one).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Sequence

from renderer.errors import RendererError, UsageError


def _run(prog: str, body: Callable[[], int | None]) -> int:
    try:
        return int(body() or 0)
    except UsageError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2
    except RendererError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - last resort: one line, not a traceback
        if os.environ.get("RENDERER_DEBUG"):
            raise
        print(f"{prog}: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


def main_render(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="render-turntable")
    args = parser.parse_args(argv)
    raise SystemExit(_run(parser.prog, lambda: 0))


def main_score(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="score-clips")
    args = parser.parse_args(argv)
    raise SystemExit(_run(parser.prog, lambda: 0))


def main_distort(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="distort-mesh",
        description="Make a distorted copy of a textured model (the study's stimuli): "
        "geometry operations run first (simplify, smooth, quantize), then texture ones "
        "(subsample, jpeg). Writes OUTDIR/<stem>.obj|.glb, textures and distortion.json.")
    parser.add_argument("model", nargs="?", metavar="MODEL", help=".obj, .gltf or .glb file")
    parser.add_argument("-o", "--output", metavar="OUTDIR",
                        help="output folder (replaced as a whole if it is a previous output)")
    parser.add_argument("--quantize", metavar="BITS",
                        help="positions on a grid of 2^BITS levels over the largest side (4-24)")
    parser.add_argument("--simplify", metavar="FRACTION",
                        help="remove this fraction of the vertices (quadric edge collapse)")
    parser.add_argument("--simplify-method", default="texture", choices=("texture", "plain"),
                        help="texture-aware quadric (default) or plain quadric (drops UVs)")
    parser.add_argument("--smooth", metavar="ITERATIONS", help="Laplacian smoothing iterations")
    parser.add_argument("--smooth-method", default="laplacian", choices=("laplacian", "taubin"),
                        help="lambda only (default) or Taubin's lambda|mu pairs")
    parser.add_argument("--smooth-weights", default="uniform", choices=("uniform", "cotangent"))
    parser.add_argument("--smooth-lambda", metavar="L", default="0.5",
                        help="step factor lambda (default 0.5)")
    parser.add_argument("--smooth-mu", metavar="MU", default=None,
                        help="Taubin's mu (default -0.5263, i.e. k_PB = 0.1)")
    parser.add_argument("--jpeg", metavar="QUALITY", help="re-encode textures as JPEG (1-100)")
    parser.add_argument("--subsample", metavar="FRACTION",
                        help="resize textures to round(size * FRACTION) per side")
    parser.add_argument("--subsample-filter", default="bilinear",
                        choices=("bilinear", "bilinear-point"),
                        help="Pillow's antialiased bilinear (default) or 4-tap point bilinear")
    parser.add_argument("--preset", action="append", metavar="MODEL:ID",
                        help="a Table II distortion, e.g. squirrel:Q3 (repeat for compounds)")
    parser.add_argument("--list-presets", action="store_true", help="print the presets and exit")
    parser.add_argument("--texture", metavar="PATH", help="texture for an OBJ without mtllib")
    parser.add_argument("--allow-missing-textures", action="store_true")
    parser.add_argument("--json", action="store_true", help="print distortion.json on stdout")
    args = parser.parse_args(argv)

    def body() -> int:
        import json

        from renderer.distort import distort, preset_lines

        if args.list_presets:
            print("\n".join(preset_lines()))
            return 0
        if not args.model or not args.output:
            raise UsageError("give a MODEL and -o OUTDIR (or --list-presets)")

        def number(flag: str, text: str | None, kind: type) -> int | float | None:
            if text is None:
                return None
            try:
                return kind(text)
            except ValueError:
                what = "an integer" if kind is int else "a number"
                raise UsageError(f"--{flag} {text}: expected {what}") from None

        options = {
            "quantize": number("quantize", args.quantize, int),
            "simplify": number("simplify", args.simplify, float),
            "smooth": number("smooth", args.smooth, int),
            "jpeg": number("jpeg", args.jpeg, int),
            "subsample": number("subsample", args.subsample, float),
            "smooth_lambda": number("smooth-lambda", args.smooth_lambda, float),
        }
        mu = number("smooth-mu", args.smooth_mu, float)
        if mu is not None:
            options["smooth_mu"] = mu
        record = distort(
            args.model, args.output, **options, preset=args.preset,
            simplify_method=args.simplify_method, smooth_method=args.smooth_method,
            smooth_weights=args.smooth_weights, subsample_filter=args.subsample_filter,
            texture=args.texture, allow_missing_textures=args.allow_missing_textures)
        for warning in record["warnings"]:
            print(f"{parser.prog}: warning: {warning}", file=sys.stderr)
        if args.json:
            print(json.dumps(record, indent=2))
        else:
            out = record["output"]
            ops = ", ".join(op["op"] for op in record["operations"]) or "none (copy)"
            print(f"{args.output}/{out['model']}: {ops}; {out['vertices']} vertices, "
                  f"{out['faces']} faces", file=sys.stderr)
        return 0

    raise SystemExit(_run(parser.prog, body))


def main_study(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="run-study")
    args = parser.parse_args(argv)
    raise SystemExit(_run(parser.prog, lambda: 0))
