"""Command-line interface (thin layer over the library, one error handler).

Exit codes (also in the README):

==  ==========================================================================
0   success
1   the run finished but some jobs failed (rows say why)
2   bad input: command-line option, study file, parameter out of range
3   file-system problem: output/cache not writable, refused output directory
4   internal error (a bug): one line, set CDDOPT_DEBUG=1 for the traceback
130 interrupted (Ctrl-C)
143 terminated (SIGTERM)
==  ==========================================================================
"""

from __future__ import annotations

# First: importing cli_app sets the BLAS thread variables (cli_app.BLAS_THREAD_VARS)
# before numpy is imported anywhere in this process.
from cddopt.cli_app import (
    EXIT_OK,
    _fail,
    _on_sigterm,
    _quiet_broken_pipe,
    app,
    command,
    emit_json,
)

# isort: split
from typing import Annotated

import typer


# --------------------------------------------------------------------------- bounds
def _check_beam_options(radius: float, lengths: list[float], n_elements: int,
                        n_solves: int, option: str) -> None:
    """The rules of the study file for `modes`/`lpv`: a plausible radius and lengths
    ("did you give mm?"), 1…MAX_ELEMENTS elements, and the FE time estimated before any
    work (printed when long, exit 2 beyond an hour)."""
    from cddopt.model import MAX_ELEMENTS, BeamParameters
    from cddopt.study.schema import (
        FE_NOTE_SECONDS,
        MAX_INTERACTIVE_SECONDS,
        fe_seconds,
        length_problem,
        radius_problem,
    )

    if radius > 0 and (msg := radius_problem(radius, "--radius")):  # <= 0: the model's
        _fail(msg)
    total = BeamParameters().total_length
    for l in lengths:
        if l > 0 and (msg := length_problem(l, total)):
            _fail(msg)
    if not 1 <= n_elements <= MAX_ELEMENTS:
        return  # the FE model's own message
    seconds = fe_seconds(n_elements, n_solves)
    what = f"{n_solves} FE solve(s) of {n_elements} elements ({option})"
    if seconds > MAX_INTERACTIVE_SECONDS:
        _fail(f"{what} would take about {seconds:.3g} s, more than the "
              f"{MAX_INTERACTIVE_SECONDS:g} s cddopt runs interactively; use fewer elements or "
              "lengths (or a study file: its stages are cached)")
    if seconds > FE_NOTE_SECONDS:
        typer.echo(f"note: {what}: about {seconds:.0f} s", err=True)


# --------------------------------------------------------------------------- modes
@command()
def modes(
    radius: Annotated[float, typer.Option(help="Beam radius r, m (> 0).")] = 0.012,
    length: Annotated[list[float] | None, typer.Option(
        help="Free length l, m, in (0, 0.53]; repeat for several.")] = None,
    n_elements: Annotated[int, typer.Option(help="Beam elements, 1...1000.")] = 100,
    n_modes: Annotated[int, typer.Option(help="Fixed-interface modes kept by CB (>= 1).")] = 2,
    theory: Annotated[str, typer.Option(help="euler-bernoulli | timoshenko")] = (
        "euler-bernoulli"),
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Natural frequencies (Hz) of the full FE model, the fixed-interface modes and the
    Craig–Bampton reduced model, per length."""
    from cddopt.fem import assemble_beam, fe_modes
    from cddopt.model import BeamParameters
    from cddopt.reduction import craig_bampton

    params = BeamParameters()
    lengths = length or [0.53, 0.43, 0.33]
    _check_beam_options(radius, lengths, n_elements, len(lengths), "one per --length")
    fe_hz, fi_hz, red_hz = [], [], []
    for l in lengths:
        fe = assemble_beam(radius, l, params, n_elements, theory)  # type: ignore[arg-type]
        if not 1 <= n_modes <= fe.n_dof - 1:
            _fail(f"--n-modes must be in [1, {fe.n_dof - 1}] for {n_elements} elements, "
                  f"got {n_modes}")
        cb = craig_bampton(fe, n_modes, params.damping_ratio)
        fe_hz.append(fe_modes(fe, min(4, fe.n_dof)).freq_hz)
        fi_hz.append(cb.fixed_interface_hz)
        red_hz.append(cb.freq_hz)
    if as_json:
        emit_json({"radius": radius, "lengths": lengths, "fe_hz": fe_hz,
                   "fixed_interface_hz": fi_hz, "reduced_hz": red_hz})
        return
    typer.echo(f"radius {radius} m, {n_elements} {theory} elements, {n_modes} CB modes")
    typer.echo(f"{'l [m]':>7} | {'full FE, first 4 [Hz]':>36} | {'fixed-interface [Hz]':>22} "
               f"| reduced [Hz]")
    for l, a, b, c in zip(lengths, fe_hz, fi_hz, red_hz, strict=True):
        typer.echo(f"{l:7.3f} | {' '.join(f'{v:8.2f}' for v in a):>36} | "
                   f"{' '.join(f'{v:9.2f}' for v in b):>22} | "
                   f"{' '.join(f'{v:8.2f}' for v in c)}")


# --------------------------------------------------------------------------- lpv
@command()
def lpv(
    radius: Annotated[float | None, typer.Option(
        help="Beam radius r, m (> 0); default: the paper study's nominal radius.",
        show_default=False)] = None,
    grid: Annotated[int | None, typer.Option(
        help="Grid lengths over [0.33, 0.53] m (>= 2); default: the paper study's.",
        show_default=False)] = None,
    degree: Annotated[int | None, typer.Option(
        help="Polynomial degree of the fit (>= 1); default: the paper study's.",
        show_default=False)] = None,
    basis: Annotated[str | None, typer.Option(
        help="Basis f(l): 'l' (paper's affine law), 'power:K' for l^K (e.g. power:-1.5), "
             "or 'auto' (the l^k of least off-grid frequency error); default: the paper "
             "study's (auto).", show_default=False)] = None,
    gain: Annotated[str, typer.Option(
        help="Fitted gain: low-frequency (rigid-body G(0)) | high-frequency (k).")] = (
        "low-frequency"),
    n_elements: Annotated[int | None, typer.Option(
        help="Beam elements, 1...1000; default: the paper study's.", show_default=False)
    ] = None,
    n_modes: Annotated[int | None, typer.Option(
        help="Fixed-interface modes kept by CB (>= 1); default: the paper study's.",
        show_default=False)] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Fit the affine LPV models a_g/F_m and a_m/F_m; print coefficients and fit quality.

    Every default is the shipped paper study's (model.fit, model.grid, model.fem,
    model.reduction, nominal_radius), as for `simulate`."""
    from cddopt.chain import basis_summary, length_grid, lpv_fit_report
    from cddopt.cli_simulate import DEFAULTS_STUDY
    from cddopt.lpv import Basis
    from cddopt.study.schema import load_study

    m0 = load_study(DEFAULTS_STUDY)
    radius = m0.nominal_radius if radius is None else radius
    grid = m0.model.grid.n_lengths if grid is None else grid
    degree = m0.model.fit.degree if degree is None else degree
    basis = m0.model.fit.basis if basis is None else basis
    n_elements = m0.model.fem.n_elements if n_elements is None else n_elements
    n_modes = m0.model.reduction.n_modes if n_modes is None else n_modes

    if grid < degree + 1:
        _fail(f"--grid must be >= degree + 1 = {degree + 1} lengths, got {grid}")
    if grid > 400:  # the study file's model.grid.n_lengths range
        _fail(f"--grid must be <= 400 lengths, got {grid}")
    _check_beam_options(radius, [], n_elements, 2 * grid - 1, "grid and off-grid lengths")
    b = basis if basis.strip() == "auto" else Basis.parse(basis, degree)
    g = length_grid(grid)
    if gain not in ("low-frequency", "high-frequency"):
        _fail(f"--gain must be low-frequency or high-frequency, got {gain!r}")
    model, quality, choice = lpv_fit_report(radius, g, b, n_elements=n_elements,
                                            n_modes=n_modes, gain_kind=gain,  # type: ignore
                                            degree=degree)
    b = model.ag.basis
    selection = basis_summary(basis.strip(), model,
                              max(q["offgrid_freq_rel_err"] for q in quality.values()), choice)
    models = {}
    for name in ("ag", "am"):
        m = getattr(model, name)
        laws = (list(m.pole_omega) + list(m.pole_zeta) + list(m.pole_real)
                + list(m.zero_omega) + list(m.zero_zeta) + list(m.zero_real) + [m.gain])
        models[name] = {"coefficients": {q.name: q.coefficients() for q in laws},
                        **quality[name]}
    if as_json:
        emit_json({"radius": radius, "grid": g, "degree": degree, "basis": b.label,
                   "basis_selection": selection, "gain": gain, "models": models})
        return
    typer.echo(f"radius {radius} m, {grid} lengths over [0.33, 0.53] m, "
               f"q(l) = sum_j c_j f^j, f = {b.label}, degree {degree}, {gain} gain")
    if choice is not None:
        typer.echo(f"basis auto: f = {b.label} chosen, off-grid natural-frequency error "
                   f"{100 * selection['offgrid_freq_rel_err']:.3f} %; candidates: "
                   + ", ".join(f"{c['label']} {100 * c['offgrid_freq_rel_err']:.3f} %"
                               for c in selection["candidates"]))
    typer.echo("units: omega rad/s, zeta -, real roots rad/s, gain m/s^2/N (k or G(0)); "
               "c_0 first")
    for name, m in models.items():
        typer.echo(f"\n{name}/F_m")
        for q, c in m["coefficients"].items():
            typer.echo(f"  {q:<14} " + " ".join(f"{v: .6e}" for v in c))
        typer.echo(f"  fit quality (max relative error): natural frequency grid "
                   f"{100 * m['grid_freq_rel_err']:.3f} %, off-grid "
                   f"{100 * m['offgrid_freq_rel_err']:.3f} %; FRF 1-1000 Hz grid "
                   f"{100 * m['grid_frf_rel_err']:.1f} %, off-grid "
                   f"{100 * m['offgrid_frf_rel_err']:.1f} % "
                   f"({m['offgrid_frf_db_err']:.2f} dB)")


# --------------------------------------------------------------------------- schema
@command()
def schema() -> None:
    """Print the study-file reference (every key: type, default, unit, range) as markdown;
    `cddopt schema > docs/study-file.md` regenerates the committed copy."""
    from cddopt.study.schema_doc import schema_markdown

    typer.echo(schema_markdown(), nl=False)


def main() -> None:
    """Console entry point (SIGTERM is handled like Ctrl-C, with exit 143; a closed
    pipe on stdout ends quietly with exit 0; numerical warnings are one located line)."""
    import signal
    import sys

    signal.signal(signal.SIGTERM, _on_sigterm)
    from threadpoolctl import threadpool_limits

    from cddopt.study.runner import located_warnings

    located_warnings()
    # One BLAS thread for the whole command, as every study stage already runs: the
    # dense problems here are small (a 200 x 200 eigh per FE model), and on a busy
    # 2-core machine OpenBLAS's second thread made each 30x slower (0.4 against 0.015 s,
    # measured 2026-12-17 at load 10); the numbers do not depend on it.
    threadpool_limits(limits=1)
    try:
        app()
    except BrokenPipeError:  # raised outside a command (e.g. while printing help)
        _quiet_broken_pipe()
        sys.exit(EXIT_OK)


# the study commands (run, report, cache) and `simulate` register themselves on `app`
from cddopt import cli_export, cli_init, cli_simulate, cli_study  # noqa: E402,F401
