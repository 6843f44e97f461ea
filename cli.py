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
from pathlib import Path
from typing import TYPE_CHECKING

from renderer.core.errors import RendererError, UsageError
from renderer.metrics.registry import metric_names

if TYPE_CHECKING:  # the output layer is imported by the commands that write
    from renderer.core.output import Outputs
    from renderer.metrics.tables import Rows


def _run(prog: str, body: Callable[[], int | None]) -> int:
    from renderer.core.output import safe_text
    from renderer.core.signals import Terminated, terminate_as_interrupt

    try:
        # SIGTERM and SIGHUP unwind like Ctrl-C, so temporaries are removed on the way out.
        with terminate_as_interrupt():
            return int(body() or 0)
    except UsageError as exc:
        print(f"{prog}: error: {safe_text(str(exc))}", file=sys.stderr)
        return 2
    except RendererError as exc:
        print(f"{prog}: error: {safe_text(str(exc))}", file=sys.stderr)
        return 1
    except Terminated as exc:
        print(f"{prog}: terminated ({exc})", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - last resort: one line, not a traceback
        if os.environ.get("RENDERER_DEBUG"):
            raise
        print(f"{prog}: internal error: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1


def _render_params() -> list:
    from renderer.io.encode import ENCODER_PARAMS
    from renderer.render.gl import BACKEND_PARAM
    from renderer.render.scene import SCENE_PARAMS

    return [*SCENE_PARAMS, *ENCODER_PARAMS, BACKEND_PARAM]


def _metavar(param) -> str:
    if param.metavar:
        return param.metavar
    if param.choices:
        return "|".join(map(str, param.choices))
    return "true|false" if param.kind is bool else param.kind.__name__.upper()


def _default_text(param) -> str:
    if isinstance(param.default, tuple):
        return ",".join(map(str, param.default))
    return str(param.default).lower() if isinstance(param.default, bool) else str(param.default)


def _parsed(params, args: argparse.Namespace) -> dict:
    """The options the user gave, each parsed and checked by its parameter."""
    from renderer.core.params import ParamError

    values = {}
    for param in params:
        text = getattr(args, param.name)
        if text is None:
            continue
        try:
            values[param.name] = param.parse(text)
        except ParamError as exc:
            raise UsageError(f"{param.flag} {text}: {exc}") from None
    return values


def _render_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="render-turntable",
        description="Render the turntable stimulus clip of a textured model (Guo et al. 2016).")
    p.add_argument("model", nargs="?", help="OBJ, glTF or GLB file")
    p.add_argument("--demo", action="store_true", help="render the built-in demo model")
    p.add_argument("--inspect", action="store_true",
                   help="print materials, textures, counts and bounding box, render nothing")
    from renderer.render import MODES

    p.add_argument("--mode", choices=[*MODES, "both"], default="shaded")
    p.add_argument("-o", "--output", help="output clip, or a folder ending in '/'")
    p.add_argument("--scene", help="scene preset name or TOML path (default guo2016)")
    # Scene, encoder and backend options come from the parameters that define them, so the
    # command line, a study's [render] table and the API accept the same keys and values;
    # values are checked in the command (one-line usage errors), not by argparse.
    from renderer.render.scene import SCENE_KEYS

    for param in _render_params():
        where = "the scene's" if param.name in SCENE_KEYS else _default_text(param)
        p.add_argument(*param.flags, dest=param.name, metavar=_metavar(param),
                       help=f"{param.doc} (default: {where})")
    p.add_argument("--camera-from", metavar="SIDECAR",
                   help="reuse camera, light and rotation centre of another clip's .json")
    p.add_argument("--texture", help="texture for an OBJ without mtllib")
    p.add_argument("--allow-missing-textures", action="store_true",
                   help="render Kd with a warning where a texture is missing")
    p.add_argument("--json", action="store_true", help="print the sidecars (a JSON list)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar, no warnings")
    return p


def main_render(argv: Sequence[str] | None = None) -> int:
    parser = _render_parser()
    args = parser.parse_args(argv)
    if args.demo == bool(args.model):
        parser.error("give a MODEL file or --demo (not both)")

    def body() -> int:
        from renderer.core.output import check_outputs, json_text, write_stdout
        from renderer.load import inspect_model
        from renderer.render.turntable import render_inputs, render_output, render_turntables

        if args.demo:
            from renderer.render.turntable import demo_model_path

            model_path = demo_model_path()
        else:
            model_path = args.model
        if args.inspect:
            report = inspect_model(model_path, texture=args.texture,
                                   allow_missing_textures=args.allow_missing_textures)
            write_stdout(json_text(report, indent=2) if args.json
                         else _format_inspect(report) + "\n")
            return 0
        modes = ("shaded", "albedo") if args.mode == "both" else (args.mode,)
        options = _parsed(_render_params(), args)
        check_outputs([render_output(model_path, modes, args.output,
                                     options.get("codec", "h264"))],
                      inputs=render_inputs(model_path, args.texture, args.camera_from,
                                           args.scene))
        sidecars = render_turntables(
            model_path, modes, args.output, args.scene, camera_from=args.camera_from,
            texture=args.texture, allow_missing_textures=args.allow_missing_textures,
            progress=False if args.quiet else None, **options)
        for info in sidecars:
            if not args.quiet:
                for warning in info["warnings"]:
                    print(f"{parser.prog}: warning: {warning}", file=sys.stderr)
                if not args.json:
                    print(f"{info['clip']}: {info['frames']} frames "
                          f"{info['width']}x{info['height']} {info['mode']}", file=sys.stderr)
        if args.json:
            write_stdout(json_text(sidecars, indent=2))
        return 0

    raise SystemExit(_run(parser.prog, body))


def _format_inspect(report: dict) -> str:
    import json

    from renderer.core.output import safe

    lines = []
    for key, value in safe(report).items():
        if isinstance(value, list) and value and isinstance(value[0], dict):
            lines.append(f"{key}:")
            lines.extend(f"  - {json.dumps(item)}" for item in value)
        else:
            lines.append(f"{key}: {json.dumps(value) if not isinstance(value, str) else value}")
    return "\n".join(lines)


def main_score(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="score-clips",
        description="Score distorted clips against a reference clip with Video-PSNR, "
                    "Video-MS-SSIM and Video-DCT (frame by frame, then averaged). Clips are "
                    "video files or folders of frame_00000.png...")
    parser.add_argument("reference", help="reference clip")
    parser.add_argument("distorted", nargs="+", help="distorted clip(s)")
    video_metrics = ",".join(metric_names("video"))
    parser.add_argument("--metrics", default=video_metrics,
                        help=f"comma-separated subset of {video_metrics} (default: all)")
    parser.add_argument("--channel", choices=("y", "rgb"), default="y",
                        help="y: luma, like for like (the stored Y plane of YUV clips; "
                             "BT.601 luma when all clips are RGB; RGB clips among YUV ones "
                             "converted to the YUV clips' Y as the encoder does); rgb: mean "
                             "of the per-channel values (default: y)")
    parser.add_argument("--json", metavar="FILE|-", help="write all results as JSON ('-': "
                                                         "stdout, replacing the table)")
    parser.add_argument("--csv", metavar="FILE|-", help="write one row per frame per clip "
                                                       "('-': stdout, replacing the table)")
    parser.add_argument("--truncate", action="store_true",
                        help="score the common prefix of clips of different lengths")
    parser.add_argument("--quiet", action="store_true",
                        help="no progress bar, warnings or table")
    args = parser.parse_args(argv)

    def body() -> int:
        from renderer.metrics import score_clips
        from renderer.metrics.tables import clip_csv, clip_table

        # Before scoring, which can take minutes: a bad output path fails now, by name.
        outputs = _score_outputs(args, [args.reference, *args.distorted])
        metrics = [m.strip() for m in args.metrics.split(",") if m.strip()]
        result = score_clips(args.reference, args.distorted, metrics=metrics,
                             channel=args.channel, truncate=args.truncate,
                             progress=False if args.quiet else None,
                             warn=None if args.quiet else
                             (lambda msg: print(f"{parser.prog}: warning: {msg}",
                                                file=sys.stderr)))
        _write_scores(outputs, result, clip_csv, clip_table, args.quiet)
        return 0

    raise SystemExit(_run(parser.prog, body))


def _score_outputs(args: argparse.Namespace, inputs: Sequence[str | Path]) -> Outputs:
    """score-clips' and score-meshes' --json and --csv, checked against their inputs."""
    from renderer.core.output import Output, Outputs

    return Outputs([Output("--json", args.json, stdout=True),
                    Output("--csv", args.csv, stdout=True)], inputs=inputs)


def _write_scores(outputs: Outputs, result: dict, csv_rows: Callable[[dict], Rows],
                  table: Callable[[dict], tuple[list[str], list[list[str]]]],
                  quiet: bool) -> None:
    """The results as JSON, CSV and a table, each where its option says."""
    from renderer.core.output import table_text

    outputs.json("--json", result)
    outputs.csv("--csv", *csv_rows(result))
    if not quiet:
        title, rows = table(result)
        outputs.table(table_text(rows, title))


def main_score_meshes(argv: Sequence[str] | None = None) -> int:
    from renderer.metrics.registry import METRICS

    mesh_metrics = ",".join(metric_names("mesh"))
    parser = argparse.ArgumentParser(
        prog="score-meshes",
        description="Score distorted models against a reference model with the mesh and "
                    "texture metrics of Guo et al. 2016 (docs/mesh-metrics.md). Models: OBJ "
                    "(+MTL), glTF, GLB; OFF and PLY for the geometry metrics.",
        epilog="metrics: " + "; ".join(f"{m}: {METRICS[m].doc}"
                                       for m in metric_names("mesh")))
    parser.add_argument("reference", help="reference model")
    parser.add_argument("distorted", nargs="+", help="distorted model(s)")
    parser.add_argument("--metrics", metavar="LIST",
                        help=f"comma-separated subset of {mesh_metrics} (default: all that "
                             f"apply; the texture metrics need textured models)")
    parser.add_argument("--json", metavar="FILE|-", help="write all results as JSON ('-': "
                                                         "stdout, replacing the table)")
    parser.add_argument("--csv", metavar="FILE|-", help="write one row per distorted model "
                                                       "('-': stdout, replacing the table)")
    parser.add_argument("--local", action="store_true",
                        help="add per-vertex msdm2 and sdcd values to the JSON (one per vertex "
                             "of the distorted file, in its order)")
    seen: set[str] = set()
    for name in metric_names("mesh"):
        for param in METRICS[name].params:
            if param.name in seen:
                continue
            seen.add(param.name)
            parser.add_argument(param.flag, dest=param.name, metavar=param.metavar or "X",
                                type=param.argparse_type(),
                                help=f"{param.doc}; {param.describe()} (default "
                                     f"{param.default})")
    parser.add_argument("--quiet", action="store_true", help="no table")
    args = parser.parse_args(argv)

    def body() -> int:
        from renderer.load import input_files
        from renderer.metrics import score_meshes
        from renderer.metrics.tables import mesh_csv, mesh_table

        # Before scoring, which can take minutes: a bad output path fails now, by name.
        outputs = _score_outputs(args, [f for model in (args.reference, *args.distorted)
                                        for f in input_files(model)])
        metrics = None if args.metrics is None else args.metrics.split(",")
        params = {name: getattr(args, name) for name in seen}
        result = score_meshes(args.reference, args.distorted, metrics=metrics,
                              local=args.local, params=params)
        _write_scores(outputs, result, mesh_csv, mesh_table, args.quiet)
        return 0

    raise SystemExit(_run(parser.prog, body))


def _distort_parser() -> argparse.ArgumentParser:
    from renderer.distortions.registry import OPERATIONS

    parser = argparse.ArgumentParser(
        prog="distort-mesh",
        description="Make a distorted copy of a textured model (the study's stimuli): "
        "geometry operations run first (simplify, smooth, quantize), then texture ones "
        "(subsample, jpeg). Writes OUTDIR/<stem>.obj|.glb, textures and distortion.json.")
    parser.add_argument("model", nargs="?", metavar="MODEL", help=".obj, .gltf or .glb file")
    parser.add_argument("-o", "--output", metavar="OUTDIR",
                        help="output folder (replaced as a whole if it is a previous output)")
    # Values are checked by the registry's parameters inside the command, so that a bad one
    # is the same one-line usage error from the CLI, the manifest and the API.
    for operation in OPERATIONS:
        parser.add_argument(operation.strength.flag, metavar=_metavar(operation.strength),
                            help=operation.doc)
        for setting in operation.settings:
            param = setting.param
            parser.add_argument(param.flag, metavar=_metavar(param), help=param.doc)
    parser.add_argument("--preset", action="append", metavar="MODEL:ID",
                        help="a Table II distortion, e.g. squirrel:Q3 (repeat for compounds)")
    parser.add_argument("--list-presets", action="store_true", help="print the presets and exit")
    parser.add_argument("--texture", metavar="PATH", help="texture for an OBJ without mtllib")
    parser.add_argument("--allow-missing-textures", action="store_true")
    parser.add_argument("--json", action="store_true", help="print distortion.json on stdout")
    return parser


def main_distort(argv: Sequence[str] | None = None) -> int:
    parser = _distort_parser()
    args = parser.parse_args(argv)

    def body() -> int:
        from renderer.core.output import Output, check_outputs, json_text, write_stdout
        from renderer.core.params import ParamError
        from renderer.distortions import distort, preset_lines
        from renderer.distortions.registry import OPERATIONS
        from renderer.load import input_files

        if args.list_presets:
            write_stdout("\n".join(preset_lines()) + "\n")
            return 0
        if not args.model or not args.output:
            raise UsageError("give a MODEL and -o OUTDIR (or --list-presets)")
        check_outputs([Output("-o", args.output, folder=True, replaces=True)],
                      inputs=input_files(args.model, args.texture))
        parameters = {}
        for operation in OPERATIONS:
            for param in (operation.strength, *(s.param for s in operation.settings)):
                text = getattr(args, param.name)
                if text is None:
                    continue
                try:
                    parameters[param.name] = param.parse(text)
                except ParamError as exc:
                    raise UsageError(f"{param.flag} {text}: {exc}") from None
        record = distort(args.model, args.output, preset=args.preset, texture=args.texture,
                         allow_missing_textures=args.allow_missing_textures, **parameters)
        for warning in record["warnings"]:
            print(f"{parser.prog}: warning: {warning}", file=sys.stderr)
        if args.json:
            write_stdout(json_text(record, indent=2))
        else:
            out = record["output"]
            ops = ", ".join(op["op"] for op in record["operations"]) or "none (copy)"
            print(f"{args.output}/{out['model']}: {ops}; {out['vertices']} vertices, "
                  f"{out['faces']} faces", file=sys.stderr)
        return 0

    raise SystemExit(_run(parser.prog, body))


def main_study(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="run-study",
        description="Run a study: distort every model, render every reference and distorted "
        "clip per mode, score them, and write OUTDIR/results.csv and results.json. Finished "
        "jobs are kept: a rerun only redoes what changed.")
    parser.add_argument("manifest", metavar="MANIFEST.toml", help="the study manifest")
    parser.add_argument("-o", "--output", metavar="OUTDIR", required=True,
                        help="study folder (created; reused by reruns)")
    parser.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                        help="run the jobs on this Dask scheduler instead of locally")
    parser.add_argument("--workers", metavar="N",
                        help="local worker processes (default: one per core)")
    parser.add_argument("--dry-run", action="store_true",
                        help="list the jobs and whether they are up to date, run nothing")
    parser.add_argument("--verify", action="store_true",
                        help="check the SHA-256 of every output of finished jobs before "
                        "trusting them (default: sizes always; contents of small or "
                        "modified files)")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="no progress bar, no warnings (failures and the summary still "
                        "print)")
    args = parser.parse_args(argv)

    def body() -> int:
        from renderer.core.output import Output, check_outputs
        from renderer.study import format_summary, run_study

        # run_study checks every job's outputs against the manifest and the files it names.
        check_outputs([Output("-o", args.output, folder=True)])
        workers = None
        if args.workers is not None:
            try:
                workers = int(args.workers)
            except ValueError:
                raise UsageError(f"--workers {args.workers}: expected an integer") from None

        # Over a progress bar, a message first clears the bar's line.
        clear = "\r\033[K" if sys.stderr.isatty() else ""

        def report(job: object, entry: dict) -> None:
            if entry["status"] == "failed":
                # Shown as it happens, so a long run does not hide a failure until the end.
                sys.stderr.write(f"{clear}{parser.prog}: {entry['id']} failed: "
                                 f"{entry['error']}\n")

        result = run_study(args.manifest, args.output, scheduler=args.scheduler,
                           workers=workers, dry_run=args.dry_run, verify=args.verify,
                           progress=False if args.quiet else None,
                           on_event=None if args.quiet else report)
        if result["cleaned"] and not args.quiet:
            print(f"{parser.prog}: removed {len(result['cleaned'])} temporary file(s) of "
                  f"killed runs (e.g. {result['cleaned'][0]})", file=sys.stderr)
        if args.dry_run:
            for job in result["jobs"]:
                print(f"{job['status']:<10}  {job['id']:<40}  {' '.join(job['outputs'])}")
            print(f"{len(result['jobs'])} jobs: {result['counts']['to run']} to run, "
                  f"{result['counts']['up to date']} up to date")
            return 0
        if not args.quiet:
            for job in result["jobs"]:
                for warning in job.get("warnings", []):
                    print(f"{parser.prog}: warning: {job['id']}: {warning}", file=sys.stderr)
        problems = [j for j in result["jobs"] if j["status"] in ("failed", "blocked")]
        for job in problems:
            print(f"{parser.prog}: {job['status']}: {job['id']}: {job['error']}",
                  file=sys.stderr)
        print(f"{parser.prog}: {format_summary(result)}; results in "
              f"{result['results']['csv']}", file=sys.stderr)
        return 0 if result["ok"] else 1

    raise SystemExit(_run(parser.prog, body))


def main_experiment(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="run-experiment",
        description="Serve a paired-comparison experiment in the browser (two clips side by "
        "side, forced choice, the next pair chosen by a sorting algorithm), storing every "
        "answer in SQLite; or, with --export, write its CSV exports and exit.")
    parser.add_argument("experiment", metavar="EXPERIMENT.toml",
                        help="the experiment file, or a run-study output folder (one set per "
                        "model x mode)")
    parser.add_argument("--db", metavar="PATH",
                        help="SQLite database (default: EXPERIMENT.sqlite beside the file, or "
                        "experiment.sqlite in a study folder); reusing it resumes")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default 127.0.0.1: this machine only; "
                        "0.0.0.0 for every interface)")
    parser.add_argument("--port", default="8080", help="TCP port (default 8080; 0: any free)")
    parser.add_argument("--allowed-hosts", metavar="NAMES", default="",
                        help="comma-separated host names the page may be opened under, "
                        "beside localhost and the --host address (with --host 0.0.0.0 also "
                        "this machine's names and addresses): e.g. a reverse proxy's name; "
                        "'*' for any. Other Host headers get 400 (DNS rebinding)")
    parser.add_argument("--export", metavar="DIR",
                        help="write judgments.csv, rankings.csv and observers.csv into DIR "
                        "and exit")
    args = parser.parse_args(argv)

    def body() -> int:
        from renderer.core.output import Output, check_outputs
        from renderer.experiment import export, serve
        from renderer.experiment.export import EXPORTS

        exports = tuple(Path(args.export) / name for name in EXPORTS) if args.export else ()
        # Serving writes the database; exporting reads it and writes the CSV files.
        outputs = [Output("--export", args.export, folder=True, files=exports)] \
            if args.export else [Output("--db", args.db)]
        check_outputs(outputs, inputs=[args.experiment, *([args.db] if args.export and args.db
                                                          else [])])
        if args.export:
            for path in export(args.experiment, args.db, args.export):
                print(path)
            return 0
        try:
            port = int(args.port)
        except ValueError:
            raise UsageError(f"--port {args.port}: expected an integer") from None
        hosts = [name for name in args.allowed_hosts.split(",") if name.strip()]
        serve(args.experiment, args.db, host=args.host, port=port, hosts=hosts,
              announce=lambda line: print(f"{parser.prog}: {line}", flush=True))
        return 0

    raise SystemExit(_run(parser.prog, body))


def main_analyze(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="analyze-study",
        description="Analyse a study (Guo et al. 2016, sections 3.5-4): subjective scores "
        "(eq. 1 vote counts, Thurstone Case V with bootstrap intervals), Kendall's W, "
        "shaded-vs-albedo t-tests, metric correlations after the VQEG logistic, the "
        "combined metrics' leave-one-model-out weights, and the figures. Writes "
        "REPORTDIR/report.md, scores.csv, agreement.csv, ttests.csv, correlations.csv, "
        "alpha.csv and figures/*.png.")
    parser.add_argument("--rankings", required=True, metavar="rankings.csv",
                        help="run-experiment's rankings export")
    parser.add_argument("--objective", required=True, metavar="results.csv",
                        help="run-study's results table")
    parser.add_argument("--judgments", metavar="judgments.csv",
                        help="run-experiment's judgments export (optional: per-set "
                        "experiment summary and consistency check)")
    parser.add_argument("-o", "--output", required=True, metavar="REPORTDIR",
                        help="report folder (replaced as a whole if it is a previous report)")
    parser.add_argument("--score", choices=("vote", "thurstone"), default="vote",
                        help="subjective score the objective side uses (default vote: eq. 1, "
                        "as the paper)")
    parser.add_argument("--bootstrap", metavar="N", default="1000",
                        help="bootstrap resamples of the observers (default 1000; 0 = none)")
    parser.add_argument("--seed", metavar="S", default="0", help="bootstrap seed (default 0)")
    parser.add_argument("--prior-sd", metavar="JOD|none", default=None,
                        help="Thurstone prior standard deviation in JOD (default 3); 'none' "
                        "for plain maximum likelihood")
    parser.add_argument("--alpha-pooling", choices=("pooled", "mean"), default="pooled",
                        help="Spearman over the other models' stimuli pooled (default) or "
                        "averaged per model, for alpha.csv and the cross-validated metrics")
    parser.add_argument("--fqm-components", metavar="GEOMETRY,TEXTURE",
                        default="fqm_geometry,fqm_texture",
                        help="results.csv columns of FQM's two error terms, for its weight")
    parser.add_argument("--distortion-metrics", metavar="NAMES", default="",
                        help="extra columns where higher means worse (negated for the signs)")
    parser.add_argument("--similarity-metrics", metavar="NAMES", default="",
                        help="extra columns where higher means better")
    parser.add_argument("-q", "--quiet", action="store_true",
                        help="no progress bar, no data-problem lines (they stay in report.md)")
    args = parser.parse_args(argv)

    def body() -> int:
        from renderer.analysis import analyze
        from renderer.core.output import Output, check_outputs

        check_outputs([Output("-o", args.output, folder=True, replaces=True)],
                      inputs=[p for p in (args.rankings, args.objective, args.judgments) if p])
        def integer(flag: str, text: str) -> int:
            try:
                return int(text)
            except ValueError:
                raise UsageError(f"--{flag} {text}: expected an integer") from None

        prior_sd: float | None
        if args.prior_sd is None:
            from renderer.analysis.subjective import PRIOR_SD

            prior_sd = PRIOR_SD
        elif args.prior_sd.lower() == "none":
            prior_sd = None
        else:
            try:
                prior_sd = float(args.prior_sd)
            except ValueError:
                raise UsageError(f"--prior-sd {args.prior_sd}: expected a number or "
                                 "'none'") from None
        components = [c.strip() for c in args.fqm_components.split(",")]
        if len(components) != 2 or not all(components):
            raise UsageError(f"--fqm-components {args.fqm_components}: expected two column "
                             "names, GEOMETRY,TEXTURE")
        directions = {}
        for flag, direction in (("distortion-metrics", "distortion"),
                                ("similarity-metrics", "similarity")):
            for name in filter(None, (n.strip() for n in getattr(
                    args, flag.replace("-", "_")).split(","))):
                if directions.get(name, direction) != direction:
                    raise UsageError(f"--{flag}: {name} is also given the other direction")
                directions[name] = direction
        result = analyze(args.rankings, args.objective, args.judgments, args.output,
                         score=args.score, bootstrap=integer("bootstrap", args.bootstrap),
                         seed=integer("seed", args.seed), prior_sd=prior_sd,
                         alpha_pooling=args.alpha_pooling, directions=directions or None,
                         fqm_components=(components[0], components[1]),
                         progress=False if args.quiet else None)
        if not args.quiet:
            for problem in result["problems"]:
                print(f"{parser.prog}: warning: {problem}", file=sys.stderr)
        print(f"{parser.prog}: {len(result['agreement'])} sets, {len(result['scores'])} "
              f"stimuli, {len(result['problems'])} data problem(s); report in "
              f"{result['out_dir']}/report.md", file=sys.stderr)
        return 0

    raise SystemExit(_run(parser.prog, body))
