"""``cddopt init NAME [--from BASE]`` — write a commented study file that extends a
shipped study (or a file) and changes nothing yet.

The file holds ``name`` and ``extends`` and, commented out, the settings a new study
usually changes, with the base's values: uncomment a line to change that one key (a
partial section changes only its own keys, :func:`cddopt.study.loader.deep_merge`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from cddopt.cli_app import EXIT_IO, _fail, command


def study_template(name: str, base: str, study) -> str:
    """The text of a new study ``name`` extending ``base`` (whose loaded ``study`` gives
    the commented values)."""
    c = study.controller
    w = c.setpoint_weights
    radii = ", ".join(f"{r:.3f}" for r in study.radii)
    fmax = "null" if c.force_limit is None else f"{c.force_limit:g}"
    strokes = [f"#   {k}: {{reference: {{amplitude: {t.reference.amplitude:g}}}}}   # m, "
               "the stroke of every move" for k, t in study.trajectories.items()
               if hasattr(t.reference, "amplitude")]
    return "\n".join([
        f"# Study {name!r}: the study {base!r} with what this file changes.",
        "# Every key not set here is the base's; a partial section (e.g. controller:",
        "# {force_limit: 1500.0}) changes only its own keys. Uncomment a line to change it.",
        "# Every key, its unit, default and range: `cddopt schema` (docs/study-file.md).",
        "# Run: cddopt run " + f"{name}.yaml --summary; then cddopt report results/{name} --html",
        f"name: {name}",
        f"extends: {base}",
        "",
        "# beam radii to compare, m (a radius above 0.1 m asks \"did you give mm?\")",
        f"# radii: [{radii}]",
        f"# nominal_radius: {study.nominal_radius:.3f}        # m, one of the radii "
        "(Tables I and III)",
        "",
        "# controller:",
        f"#   force_limit: {fmax}              # N, the motor's peak force (null: none)",
        f"#   setpoint_weights: {{proportional: {w.proportional:g}, derivative: "
        f"{w.derivative:g}}}   # b, c in [0, 1]",
        f"#   sample_period: {'null' if c.sample_period is None else c.sample_period}"
        "               # s, the drive's; null = continuous time",
        "",
        "# trajectories:",
        *strokes,
        "",
        f"# jobs: {study.jobs}                                # parallel workers",
        "",
    ])


@command()
def init(
    name: Annotated[str, typer.Argument(help="Name of the new study; writes NAME.yaml.",
                                        show_default=False)],
    base: Annotated[str, typer.Option(
        "--from", help="The study it extends: a shipped study's name or a study file.")
    ] = "paper",
    force: Annotated[bool, typer.Option(help="Overwrite an existing NAME.yaml.")] = False,
) -> None:
    """Write NAME.yaml: a commented study file that extends a shipped study (default
    paper) and changes nothing until you uncomment a line."""
    from cddopt.study.schema import SAFE_NAME, load_study
    from cddopt.study.shipped import is_path

    if not SAFE_NAME.match(name):
        _fail(f"NAME must be 1-64 letters, digits, '-', '_', '.' (not leading '.', '-', "
              f"'_'): it names the file and the run folder; got {name!r}")
    study = load_study(base)  # a bad or unknown base: one located error, exit 2
    ref = str(Path(base).resolve()) if is_path(base) else base
    out = Path(f"{name}.yaml")
    if out.exists() and not force:
        _fail(f"{out} exists; --force overwrites it", EXIT_IO)
    text = study_template(name, ref, study)
    from cddopt.study import fsio

    try:  # the one atomic writer (never through a symlink)
        fsio.atomic_write(out, text)
    except OSError as exc:
        _fail(f"cannot write {out}: {exc.strerror or exc}", EXIT_IO)
    load_study(out)  # the file written is a valid study
    typer.echo(f"wrote {out} (extends {ref}); cddopt run {out} --dry-run checks it")
