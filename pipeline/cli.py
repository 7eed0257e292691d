"""Command line: thin wrappers, one library call each. Errors become one line and an exit status.

    python -m pipeline.cli fabricate CONFIG [--out DIR] [-q]
    python -m pipeline.cli scan-check CONFIG SCAN [--out DIR] [--scale S] [-q]
    python -m pipeline.cli config CONFIG          # print the resolved config with defaults
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .errors import PipelineError

STEP_NAMES = ("surface", "net", "patches", "unfold", "strips", "nesting")


def _fabricate(args: argparse.Namespace) -> int:
    from .chain import Job, default_out_dir, run_job
    from .config import load_config
    from .progress import Console

    cfg, path = load_config(args.config)
    out = Path(args.out) if args.out else (cfg.output.dir or default_out_dir(path))
    console = Console(quiet=args.quiet)
    run_job(Job(cfg=cfg, config_path=path, out_dir=out, console=console, until=args.until))
    console.info(f"wrote {out}/")
    return 0


def _show_config(args: argparse.Namespace) -> int:
    import yaml
    from .config import load_config

    cfg, _ = load_config(args.config)
    print(yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False), end="")
    return 0


def _scan_check(args: argparse.Namespace) -> int:
    from .progress import Console
    from .scan_report import scan_check

    console = Console(quiet=args.quiet)
    report = scan_check(args.config, args.scan, args.out, console, scale=args.scale)
    console.info(f"wrote {report['out_dir']}/")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="pipeline", description="Principal strips fabrication pipeline")
    sub = parser.add_subparsers(dest="command", required=True)
    fab = sub.add_parser("fabricate", help="surface -> net -> quads -> strips -> sheets -> cut files")
    fab.add_argument("config", help="job config: a name in configs/ (hood.yaml) or a path")
    fab.add_argument("--out", help="output folder (default out/<config name>/)")
    fab.add_argument("-q", "--quiet", action="store_true", help="no progress output")
    fab.add_argument("--until", choices=STEP_NAMES, help="stop after this stage (e.g. net, to tune the net)")
    fab.set_defaults(func=_fabricate)
    scan = sub.add_parser("scan-check", help="localise a scan of the built object against the CAD; E_D (paper 5.3)")
    scan.add_argument("config", help="the job config whose surface was built")
    scan.add_argument("scan", help="scan file: PLY, PCD, XYZ/PTS text, or a mesh")
    scan.add_argument("--out", help="output folder (default out/<config name>-scan/)")
    scan.add_argument("--scale", type=float, default=1.0, help="multiply scan coordinates (1000 for metres)")
    scan.add_argument("-q", "--quiet", action="store_true")
    scan.set_defaults(func=_scan_check)
    show = sub.add_parser("config", help="print the config with every default filled in")
    show.add_argument("config")
    show.set_defaults(func=_show_config)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except PipelineError as exc:
        for line in str(exc).splitlines() or [type(exc).__name__]:
            print(f"error: {line}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("error: interrupted; nothing was published", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
