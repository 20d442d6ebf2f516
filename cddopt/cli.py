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

import os

#: BLAS/OpenMP thread-count variables, set to one before numpy is first imported.
#: Stage results are bit-identical wherever they are computed (README "Determinism"):
#: workers (loky, dask) start their BLAS with one thread, and an OpenBLAS started with
#: several threads and limited to one at run time takes another code path than one
#: started with one (measured: the Craig–Bampton fixed-interface frequencies of a
#: 100-element beam differ in the last bits).  So this process starts the same way,
#: whatever the caller's environment says.  (Threads gain nothing here: the matrices
#: are small, and the parallelism of a run is its workers, one per core.)
BLAS_THREAD_VARS: tuple[str, ...] = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                                     "MKL_NUM_THREADS", "BLIS_NUM_THREADS",
                                     "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
for _var in BLAS_THREAD_VARS:
    os.environ[_var] = "1"

import functools  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
from typing import Annotated  # noqa: E402

import typer  # noqa: E402

from cddopt.errors import CddoptError  # noqa: E402
from cddopt.jsonsafe import finite_or_none  # noqa: E402

EXIT_OK, EXIT_PARTIAL, EXIT_INPUT, EXIT_IO, EXIT_INTERNAL = 0, 1, 2, 3, 4
#: 128 + SIGTERM, what a shell reports for a process ended by SIGTERM.
EXIT_TERMINATED = 143


class Terminated(KeyboardInterrupt):
    """Raised in the main thread on SIGTERM, so it unwinds like Ctrl-C (workers are
    stopped, temporary files removed, locks released) and ends with exit 143."""


def _on_sigterm(signum, frame) -> None:
    raise Terminated()


def _shutdown_workers() -> None:
    """Stop loky's reusable worker pool, if one was started (no orphans, no leaked
    semaphores reported by the resource tracker at exit)."""
    import sys

    if "joblib" not in sys.modules:
        return
    try:
        from joblib.externals.loky import reusable_executor

        executor = getattr(reusable_executor, "_executor", None)
        if executor is not None:
            executor.shutdown(wait=True, kill_workers=True)
    except Exception:  # noqa: BLE001 - best effort while exiting
        pass

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="cddopt — design-space explorer for mechatronic systems with "
    "configuration-dependent dynamics.",
)


def handled(func):
    """Turn the project's errors into a one-line message and a documented exit code."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except typer.Exit:
            raise
        except BrokenPipeError:  # `cddopt ... | head`: the reader has gone; not an error
            _quiet_broken_pipe()
            raise typer.Exit(EXIT_OK) from None
        except OSError as exc:  # first: CacheError is a CddoptError *and* an OSError
            _fail(f"{exc.strerror or exc} ({exc.filename})" if exc.filename else str(exc),
                  EXIT_IO)
        except (CddoptError, ValueError) as exc:
            _fail(str(exc), EXIT_INPUT)
        except Terminated:
            _shutdown_workers()
            _fail("terminated (SIGTERM); the stage results finished so far are in the cache, "
                  "a rerun continues from there", EXIT_TERMINATED)
        except KeyboardInterrupt:
            _shutdown_workers()
            _fail("interrupted", 130)
        except Exception as exc:  # noqa: BLE001 — the single last-resort handler
            if os.environ.get("CDDOPT_DEBUG"):
                raise
            _fail(f"internal error: {type(exc).__name__}: {exc} "
                  "(set CDDOPT_DEBUG=1 for the traceback)", EXIT_INTERNAL)

    return wrapper


def command(*args, **kwargs):
    """``app.command`` with the project error handler around the function."""

    def deco(func):
        if "help" not in kwargs and func.__doc__:
            kwargs["help"] = help_text(func.__doc__)
        app.command(*args, **kwargs)(handled(func))
        return func

    return deco


def help_text(doc: str) -> str:
    """A docstring as help text: each paragraph on one line (the terminal wraps it), so
    that the source's line breaks do not show as broken lines in ``--help``."""
    import inspect

    return "\n\n".join(" ".join(p.split()) for p in inspect.cleandoc(doc).split("\n\n"))


def _quiet_broken_pipe() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush stays silent."""
    import sys

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def _version(value: bool) -> None:
    if value:
        from cddopt import __version__

        typer.echo(f"cddopt {__version__}")
        raise typer.Exit(EXIT_OK)


@app.callback(help=help_text("""cddopt — design-space explorer for mechatronic systems
    with configuration-dependent dynamics.

    Exit codes: 0 ok, 1 some jobs failed, 2 bad input, 3 file-system problem, 4 internal
    error."""))
def _main(version: Annotated[bool, typer.Option(
        "--version", callback=_version, is_eager=True,
        help="Print the version and exit.")] = False) -> None:
    """The app-level options (``--version``)."""


def _fail(message: str, code: int = EXIT_INPUT) -> None:
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def _positive(name: str, value: float) -> float:
    if not (math.isfinite(value) and value > 0):
        _fail(f"{name} must be > 0, got {value!r}")
    return value


_jsonable = finite_or_none


def emit_json(obj) -> None:
    """Print exactly one JSON object on stdout."""
    typer.echo(json.dumps(_jsonable(obj), allow_nan=False))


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
    radius: Annotated[float, typer.Option(help="Beam radius r, m (> 0).")] = 0.012,
    grid: Annotated[int, typer.Option(help="Grid lengths over [0.33, 0.53] m (>= 2).")] = 20,
    degree: Annotated[int, typer.Option(help="Polynomial degree of the fit (>= 1).")] = 1,
    basis: Annotated[str, typer.Option(
        help="Basis f(l): 'l' (paper), 'power:K' for l^K (e.g. power:-1.5), or 'auto' "
             "(the l^k of least off-grid frequency error).")] = "l",
    gain: Annotated[str, typer.Option(
        help="Fitted gain: low-frequency (rigid-body G(0)) | high-frequency (k).")] = (
        "low-frequency"),
    n_elements: Annotated[int, typer.Option(help="Beam elements, 1...1000.")] = 100,
    n_modes: Annotated[int, typer.Option(help="Fixed-interface modes kept by CB (>= 1).")] = 2,
    as_json: Annotated[bool, typer.Option("--json", help="Print one JSON object.")] = False,
) -> None:
    """Fit the affine LPV models a_g/F_m and a_m/F_m; print coefficients and fit quality."""
    from cddopt.chain import basis_summary, length_grid, lpv_fit_report
    from cddopt.lpv import Basis

    if grid < degree + 1:
        _fail(f"--grid must be >= degree + 1 = {degree + 1} lengths, got {grid}")
    b = basis if basis.strip() == "auto" else Basis.parse(basis, degree)
    g = length_grid(grid)
    if gain not in ("low-frequency", "high-frequency"):
        _fail(f"--gain must be low-frequency or high-frequency, got {gain!r}")
    model, quality, choice = lpv_fit_report(radius, g, b, n_elements=n_elements,
                                            n_modes=n_modes, gain_kind=gain,  # type: ignore
                                            degree=degree)
    b = model.ag.basis
    selection = basis_summary(basis.strip(), model,
                              max(q[1].freq_rel_err for q in quality.values()), choice)
    models = {}
    for name in ("ag", "am"):
        m = getattr(model, name)
        qg, qo = quality[name]
        laws = (list(m.pole_omega) + list(m.pole_zeta) + list(m.pole_real)
                + list(m.zero_omega) + list(m.zero_zeta) + list(m.zero_real) + [m.gain])
        models[name] = {
            "coefficients": {q.name: q.coefficients() for q in laws},
            "grid_freq_rel_err": qg.freq_rel_err,
            "offgrid_freq_rel_err": qo.freq_rel_err,
            "grid_frf_rel_err": qg.frf_rel_err,
            "offgrid_frf_rel_err": qo.frf_rel_err,
            "grid_frf_db_err": qg.frf_db_err,
            "offgrid_frf_db_err": qo.frf_db_err,
        }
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
    pipe on stdout ends quietly with exit 0)."""
    import signal
    import sys

    signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        app()
    except BrokenPipeError:  # raised outside a command (e.g. while printing help)
        _quiet_broken_pipe()
        sys.exit(EXIT_OK)


# the study commands (run, report, cache) and `simulate` register themselves on `app`
from cddopt import cli_simulate, cli_study  # noqa: E402,F401
