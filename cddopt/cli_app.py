"""The command-line application shared by the command modules: the typer ``app``, the
one error handler (:func:`handled`, :func:`command`), the exit codes (listed in
:mod:`cddopt.cli`) and the output helpers.

:mod:`cddopt.cli` (the entry point), :mod:`cddopt.cli_simulate` and
:mod:`cddopt.cli_study` register their commands on this ``app``; this module imports
none of them.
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


_jsonable = finite_or_none


def emit_json(obj) -> None:
    """Print exactly one JSON object on stdout."""
    typer.echo(json.dumps(_jsonable(obj), allow_nan=False))
