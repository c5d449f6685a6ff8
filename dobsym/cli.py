"""The ``dobsym`` command.

Subcommands
-----------
``dobsym demo``
    Design the MAGLEV DOBC of Sec. 3.5 and print its gains beside the thesis' values.
``dobsym reproduce NAME [--out DIR]``
    Reproduce a thesis study (figures, tables) into an output folder; ``all`` runs every study
    that is available. Each study lives in its example module as ``reproduce(out_dir, progress)``.
``dobsym design [MODEL.toml | --example NAME] --out DIR [--verify] [--force]``
    Design the DOBC + ESO of a TOML model file (format: ``codegen/FORMAT.md``; no file: the
    built-in MAGLEV; ``--example NAME``: a model file shipped with dobsym, listed by
    ``--list-examples``) and write ``design.json``, ``report.md`` with plots and the C package
    ``c/``. ``--force`` replaces only a folder an earlier ``dobsym design`` wrote.
``dobsym --version``
    Print the version.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from .job import DesignSpec

__all__ = ["main", "REPRODUCERS", "builtin_maglev", "cli_design", "example_files"]

#: name -> "module:function" of a study's ``reproduce(out_dir: Path, progress) -> str`` (the
#: function writes its outputs into ``out_dir`` and returns the text table it printed).
REPRODUCERS: dict[str, str] = {
    "gains": "dobsym.cli:reproduce_gains",
    "maglev": "dobsym.examples.maglev_study:reproduce",
    "glucose": "dobsym.examples.glucose_study:reproduce",
    "stability": "dobsym.examples.coupled_scalar_study:reproduce",
    "predictor": "dobsym.examples.delayed_oscillator_study:reproduce",
    "robustness": "dobsym.examples.robustness_study:reproduce",
    "tuning": "dobsym.examples.tuning_study:reproduce",  # differentiable tuning, MAGLEV (Sec. 3.5)
    "servo": "dobsym.examples.servo_study:reproduce",  # DC motor servo vs PID/ADRC, no thesis case
}
#: studies with a reduced default size and a full one (``dobsym reproduce NAME --full``)
_FULL_SIZE = ("robustness",)

# thesis Sec. 3.5.2
_MAGLEV_THESIS = {
    "Kx": [-60.58, 591.18, 40061],
    "Kw0": [-0.098, 30.63, -529.13],
    "Kw1": [0.17, -0.4, -137.5],
    "Kw2": [0.007, -0.105, -4.08],
    "rejection": [-2.1, 35.97, 742.16],
}


def _fmt_row(values: Sequence[float]) -> str:
    return "[" + ", ".join(f"{v:.6g}" for v in values) + "]"


def demo_text() -> str:
    """The text printed by ``dobsym demo``: MAGLEV gains (Thm 3.3.1, r = 2) vs Sec. 3.5.2."""
    from . import examples
    from .feedback import dobc, rejection_gain

    case = examples.maglev()
    design = dobc(case.model, gamma=0.1, R=1.0, r=2)
    rej = rejection_gain(case.model, design.Kx, [0, 0, 1])
    ours = {
        "Kx": design.Kx[0],
        "Kw0": design.Kw[0][0],
        "Kw1": design.Kw[1][0],
        "Kw2": design.Kw[2][0],
        "rejection": rej[0],
    }
    lines = [
        "MAGLEV DOBC (thesis Sec. 3.5.2): gamma = 0.1, R = 1, Cz = I3, r = 2",
        f"ARE residual (relative): {design.are_residual:.2e}; "
        f"convergence bandwidth min|eig(Acl)| = {design.convergence_bandwidth:.4g} rad/s",
        "",
        f"{'gain':<12}{'dobsym':<42}{'thesis':<30}",
    ]
    for key, label in (("Kx", "Kx"), ("Kw0", "K_w,0"), ("Kw1", "K_w,1"), ("Kw2", "K_w,2"),
                       ("rejection", "K~_w (3.24)")):
        lines.append(f"{label:<12}{_fmt_row(ours[key]):<42}{_fmt_row(_MAGLEV_THESIS[key]):<30}")
    return "\n".join(lines)


def reproduce_gains(out_dir: Path, *, progress: Callable[..., None] | None = None) -> str:
    """Write the MAGLEV and glucose DOBC gains (Secs. 3.5.2, 3.6.1) beside the thesis' values.

    Writes ``gains.md`` (the printed tables, as Markdown tables) and ``gains.json`` (computed
    values only).
    """
    import json

    from . import examples
    from .feedback import dobc, rejection_gain

    if progress:
        progress(0.0, "MAGLEV")
    text = demo_text()
    g = examples.glucose()
    gd = dobc(g.model, gamma=1e-4, R=1.0, r=2)
    grej = rejection_gain(g.model, gd.Kx, g.model.Cz)
    m = examples.maglev()
    md_ = dobc(m.model, gamma=0.1, R=1.0, r=2)
    mrej = rejection_gain(m.model, md_.Kx, [0, 0, 1])
    text += "\n\n" + "\n".join([
        "Glucose DOBC (thesis Sec. 3.6.1): gamma = 1e-4, R = 1, r = 2",
        f"{'gain':<12}{'dobsym':<42}{'thesis':<30}",
        f"{'Kx':<12}{_fmt_row(gd.Kx[0]):<42}{'[-23.255, -22.434, -31920, 3.0263]':<30}",
        f"{'K_w,0..2':<12}{_fmt_row([float(k[0, 0]) for k in gd.Kw]):<42}"
        f"{'[1945.3, 3.495e5, 4.438e7]':<30}",
        f"{'K~_w (3.29)':<12}{_fmt_row(grej[0]):<42}{'[25790]':<30}",
    ])
    data = {
        "maglev": {"Kx": md_.Kx.tolist(), "Kw": [k.tolist() for k in md_.Kw],
                   "rejection": mrej.tolist(), "are_residual": md_.are_residual},
        "glucose": {"Kx": gd.Kx.tolist(), "Kw": [k.tolist() for k in gd.Kw],
                    "rejection": grej.tolist(), "are_residual": gd.are_residual},
    }
    md = [
        "# DOBC gains (Thm 3.3.1) beside the thesis' values",
        "",
        "## MAGLEV (Sec. 3.5.2): gamma = 0.1, R = 1, Cz = I3, r = 2",
        "",
        f"ARE residual (relative) {md_.are_residual:.2e}; convergence bandwidth "
        f"min abs eig(Acl) = {md_.convergence_bandwidth:.4g} rad/s.",
        "",
        "| gain | dobsym | thesis |",
        "| --- | --- | --- |",
        f"| Kx | {_fmt_row(md_.Kx[0])} | {_fmt_row(_MAGLEV_THESIS['Kx'])} |",
        *(f"| K_w,{i} | {_fmt_row(md_.Kw[i][0])} | {_fmt_row(_MAGLEV_THESIS[f'Kw{i}'])} |"
          for i in range(3)),
        f"| K~_w (3.24) | {_fmt_row(mrej[0])} | {_fmt_row(_MAGLEV_THESIS['rejection'])} |",
        "",
        "## Glucose (Sec. 3.6.1): gamma = 1e-4, R = 1, r = 2",
        "",
        "| gain | dobsym | thesis |",
        "| --- | --- | --- |",
        f"| Kx | {_fmt_row(gd.Kx[0])} | [-23.255, -22.434, -31920, 3.0263] |",
        f"| K_w,0..2 | {_fmt_row([float(k[0, 0]) for k in gd.Kw])} | [1945.3, 3.495e5, 4.438e7] |",
        f"| K~_w (3.29) | {_fmt_row(grej[0])} | [25790] |",
    ]
    out_dir = Path(out_dir)
    (out_dir / "gains.json").write_text(json.dumps(data, indent=2))
    (out_dir / "gains.md").write_text("\n".join(md) + "\n", encoding="utf-8")
    if progress:
        progress(1.0, "done")
    return text


def _resolve(name: str) -> Callable[..., str] | None:
    target = REPRODUCERS[name]
    module, _, func = target.partition(":")
    try:
        mod = importlib.import_module(module)
    except ImportError:  # pragma: no cover - every listed module ships with dobsym
        return None
    return getattr(mod, func, None)


class _Progress:
    """A plain text progress bar on stderr (no dependency)."""

    def __init__(self, label: str, stream=sys.stderr) -> None:
        self.label = label
        self.stream = stream

    def __call__(self, fraction: float, message: str = "") -> None:
        fraction = float(np.clip(fraction, 0.0, 1.0))
        width = 30
        done = int(round(fraction * width))
        bar = "#" * done + "-" * (width - done)
        self.stream.write(f"\r{self.label:<10} [{bar}] {fraction * 100:5.1f}% {message:<40}")
        if fraction >= 1.0:
            self.stream.write("\n")
        self.stream.flush()


def _cmd_reproduce(args: argparse.Namespace) -> int:
    names = list(REPRODUCERS) if args.study == "all" else [args.study]
    available = [(n, _resolve(n)) for n in names]
    missing = [n for n, fn in available if fn is None]
    if args.study != "all" and missing:
        print(f"dobsym: the study {args.study!r} is not available in this version",
              file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    for name, fn in available:
        if fn is None:
            continue
        sub = out / name
        sub.mkdir(parents=True, exist_ok=True)
        extra = {"full": True} if args.full and name in _FULL_SIZE else {}
        table = fn(sub, progress=_Progress(name), **extra)
        print(f"\n== {name} -> {sub}\n{table}")
    return 0


# thesis Sec. 3.5.3: the ESO gain of the MAGLEV study (poles approximately at s = -20)
_MAGLEV_L = [
    [75.98, -634.9, 9.207e-4], [-1.96, 80.75, 1308], [0.001644, -0.9928, 80.7],
    [2464, -0.1201, 0.05615], [0.1273, 2464, -0.8936], [0.09981, 0.5729, 2461],
    [33670, -2.195, 1.155], [2.875, 33680, -15.43], [2.044, 14.36, 33620],
    [1.739e05, -13.21, 8.021], [21.61, 1.74e05, -86.04], [14.13, 117, 1.735e05],
]


def builtin_maglev() -> DesignSpec:
    """The embedded default: MAGLEV of Sec. 3.5 (gamma = 0.1, R = 1, r = 2), the ESO gain of
    Sec. 3.5.3, sampled at 1 kHz (ZOH); the thesis' continuous chain (Thm 3.3.1), as
    ``codegen/maglev.toml``."""
    from .examples import maglev
    from .job import DesignSpec

    return DesignSpec(name="maglev", source="built-in MAGLEV (thesis Sec. 3.5)",
                      model=maglev().model, gamma=0.1, R=np.eye(1), r=2,
                      observer={"L": np.array(_MAGLEV_L)}, Ts=1e-3, method="zoh", u_min=None,
                      u_max=None, precision="double",
                      description="MAGLEV, thesis Sec. 3.5 (Table 3.1, model (3.23))",
                      chain="continuous")


def cli_design(model_file: str | None, out_dir: str, *, verify: bool = False,
               force: bool = False, stdout: Any = None, stderr: Any = None) -> int:
    """Body of ``dobsym design [MODEL.toml] --out DIR``; returns the exit status.

    2: a bad model file (the message names the key), a violated design assumption, an
    output folder that exists (without ``--force``) or may not be replaced (``--force`` on a
    folder dobsym did not write, the current folder, a parent of the model file), or that
    cannot be written (the message names the path and the reason); 1: the C build or its
    verification failed; 130: interrupted (SIGINT). SIGTERM exits with 143. Nothing is left
    behind on failure.
    """
    from .errors import CBuildError, DesignError, SolverError
    from .job import ModelFileError, load_design_file, run_design

    out = stdout if stdout is not None else sys.stdout
    err = stderr if stderr is not None else sys.stderr

    def say(stream: Any, text: str) -> None:
        stream.write(text + "\n")

    try:
        spec = builtin_maglev() if model_file is None else load_design_file(model_file)
        res = run_design(spec, out_dir, verify=verify, force=force)
    except ModelFileError as exc:
        say(err, f"dobsym design: {model_file}: {exc}")
        return 2
    except (DesignError, FileExistsError, ValueError) as exc:
        say(err, f"dobsym design: {exc}")
        return 2
    except (CBuildError, SolverError) as exc:
        say(err, f"dobsym design: {exc}")
        return 1
    except OSError as exc:  # a file system failure not already named by the job
        where = f"{exc.filename}: " if exc.filename is not None else ""
        say(err, f"dobsym design: {where}{exc.strerror or exc}")
        return 2
    except KeyboardInterrupt:
        say(err, "dobsym design: interrupted; no output written")
        return 130
    d = res.design
    say(out, f"{spec.name}: {spec.source}")
    say(out, f"  Kx = {_fmt(d.Kx)}")
    for i, k in enumerate(d.Kw):
        say(out, f"  K_w,{i} = {_fmt(k)}")
    headline = res.controller.describe().headline
    if headline:
        say(out, f"  {headline}")
    obs = (f"discrete observer: max |z| = {np.max(np.abs(res.observer_poles)):.6g}"
           if res.observer_discrete else
           f"observer poles: max Re = {np.max(res.observer_poles.real):.6g}")
    say(out, f"  {spec.chain} chain; {obs}; sampled closed loop spectral radius = "
          f"{res.spectral_radius:.8f}")
    other = next((c for n, c in res.chains.items() if n != spec.chain), None)
    if other is not None and not isinstance(other, str):
        say(out, f"  (the {other.name} chain: spectral radius {other.spectral_radius:.8f}"
              + (f", cost {other.cost:.6g} vs {res.shipped.cost:.6g}"
                 if other.cost is not None and res.shipped.cost is not None else "") + ")")
    if res.verification is not None:
        v = res.verification
        say(out, f"  C verified over {v.steps} steps: max relative difference "
              f"{v.max_rel_diff:.3g} within the a priori round-off bound {v.bound_rel:.3g} "
              f"x safety {v.safety:g} = {v.tolerance_rel:.3g} ({v.package.precision})")
    say(out, f"  wrote {res.out_dir}/ (design.json, report.md, response.png, poles.png, "
          "chains.png, c/)")
    return 0


def _fmt(a: np.ndarray) -> str:
    return "[" + "; ".join(", ".join(f"{v:.6g}" for v in row) for row in np.atleast_2d(a)) + "]"


def example_files() -> dict[str, Path]:
    """The example model files shipped with dobsym (package data ``dobsym.model_files``, which
    is ``codegen/`` in the source tree): name -> path."""
    from importlib import resources

    try:
        root: Any = resources.files("dobsym.model_files")
        found = {p.name[:-5]: Path(str(p)) for p in root.iterdir() if p.name.endswith(".toml")}
    except (ModuleNotFoundError, OSError, TypeError):  # a checkout not (re)installed
        found = {}
    if not found:
        here = Path(__file__).resolve().parent.parent / "codegen"
        found = {p.stem: p for p in here.glob("*.toml")}
    return dict(sorted(found.items()))


def format_reference() -> Path | None:
    """The model-file format reference ``FORMAT.md`` (installed copy or the checkout's)."""
    files = example_files()
    if not files:
        return None
    ref = next(iter(files.values())).parent / "FORMAT.md"
    return ref if ref.is_file() else None


def _list_examples() -> str:
    lines = []
    for name, path in example_files().items():
        text = path.read_text(encoding="utf-8").splitlines()
        desc = next((line.partition("=")[2].strip().strip('"') for line in text
                     if line.startswith("description = ")),
                    next((line.lstrip("# ") for line in text if line.startswith("#")), ""))
        lines.append(f"{name:<20} {desc}")
    return "\n".join(lines)


def _design_parser(sub: Any) -> argparse.ArgumentParser:
    examples = list(example_files())
    ref = format_reference()
    epilog = ("The model-file format (every key, type, default and the limits) is\n"
              "codegen/FORMAT.md" + (f" (installed: {ref})" if ref else "") + ".\n"
              f"Shipped examples (--example NAME): {', '.join(examples) or 'none'}.\n"
              "--force replaces only a folder an earlier `dobsym design` wrote (it carries the\n"
              "marker .dobsym-design) and that holds nothing else; never the current folder,\n"
              "one of its parents or a folder holding the model file.")
    des = sub.add_parser("design", help="design DOBC + ESO from a TOML model file; write JSON, "
                         "report and C (no file: the built-in MAGLEV)", epilog=epilog,
                         formatter_class=argparse.RawDescriptionHelpFormatter)
    des.add_argument("model", nargs="?", default=None,
                     help="TOML model file (format: codegen/FORMAT.md)")
    des.add_argument("--example", choices=examples, metavar="NAME",
                     help="design a model file shipped with dobsym (see --list-examples)")
    des.add_argument("--list-examples", action="store_true",
                     help="list the shipped example model files and exit")
    des.add_argument("--out", metavar="DIR",
                     help="output folder (must not exist, see --force); required")
    des.add_argument("--verify", action="store_true", help="build the C and check it against "
                     "the Python step (needs gcc and make)")
    des.add_argument("--force", action="store_true", help="replace an output folder that an "
                     "earlier dobsym design wrote")
    return des


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``dobsym`` console command."""
    from ._version import __version__

    parser = argparse.ArgumentParser(prog="dobsym", description=__doc__.split("\n\n")[0])
    parser.add_argument("--version", action="version", version=f"dobsym {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("demo", help="design the MAGLEV DOBC and print its gains beside the thesis'")
    rep = sub.add_parser("reproduce", help="reproduce a thesis study (figures and tables)")
    rep.add_argument("study", choices=[*REPRODUCERS, "all"])
    rep.add_argument("--out", default="dobsym-results", help="output folder (default: %(default)s)")
    rep.add_argument("--full", action="store_true", help="the full size of the studies that "
                     f"have a reduced default ({', '.join(_FULL_SIZE)})")
    des = _design_parser(sub)
    args = parser.parse_args(argv)
    if args.command == "demo":
        print(demo_text())
        return 0
    if args.command == "reproduce":
        return _cmd_reproduce(args)
    if args.command == "design":
        if args.list_examples:
            print(_list_examples())
            return 0
        if args.example is not None and args.model is not None:
            des.error("give a model file or --example NAME, not both")
        if args.out is None:
            des.error("the following arguments are required: --out")
        model = args.model if args.example is None else str(example_files()[args.example])
        return cli_design(model, args.out, verify=args.verify, force=args.force)
    parser.error(f"unknown command {args.command!r}")  # pragma: no cover
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
