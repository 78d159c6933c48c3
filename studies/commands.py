"""The studies' commands, which ``orchestrator`` finds through its entry-point group (pyproject.toml)."""

from __future__ import annotations

import sys
from pathlib import Path

from orchestrator.app.cli import cache_dir_argument
from orchestrator.errors import UserError
from orchestrator.output import check_writable

__all__ = ["add_reproduce"]


def add_reproduce(commands) -> None:
    """``orchestrator reproduce``: the paper's tables and figures regenerated beside its numbers."""
    reproduce = commands.add_parser("reproduce", help="regenerate the paper's tables and figures beside its numbers")
    reproduce.add_argument("--out", type=Path, default=Path("results/reproduce"), help="report folder")
    reproduce.add_argument("--quick", action="store_true", help="small variants (about a minute)")
    cache_dir_argument(reproduce)
    reproduce.set_defaults(handler=_reproduce)


def _reproduce(*, out: Path, quick: bool, cache_dir: Path | None = None) -> int:
    from .reproduce import reproduce

    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out}: exists and is not a folder")
    if not out.exists():
        check_writable(out)  # its parent must exist and be writable; the folder itself is created
    data = reproduce(out, quick=quick, progress=lambda text: print(f"  {text}", file=sys.stderr), cache_dir=cache_dir)
    print(f"report written to {out / 'report.md'} ({len(data['sections'])} sections, "
          f"{data['wall_time_s']:.0f} s); numbers in {out / 'report.json'}")
    return 0
