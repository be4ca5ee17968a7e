"""Progress bars for the long host loops (training epochs, the beam search), beside their JSON lines.

The rule: bars go to stderr and machine-readable lines to stdout, so `gg train ... | jq` sees only
JSON. A bar is drawn only when it is asked for (the commands' `--no-progress` turns it off) and
stderr is a terminal; piped or redirected, stderr gets nothing from it.
"""

from __future__ import annotations

import sys
from typing import Any


def make_bar(*, enabled: bool, desc: str, unit: str, total: int | None = None, initial: int = 0,
             leave: bool = True) -> Any:
    """A tqdm bar on stderr: disabled when `enabled` is False or stderr is not a TTY.

    Args:
      enabled: False turns the bar off whatever stderr is (`--no-progress`).
      desc, unit: the bar's label and the name of one step.
      total: steps expected (None: unknown, the bar counts without a percentage).
      initial: steps already done (a resumed run).
      leave: keep the finished bar on screen (False for one bar per epoch).
    """
    from tqdm import tqdm  # pylint: disable=import-outside-toplevel  (keeps `gg --help` fast)

    return tqdm(total=total, initial=initial, desc=desc, unit=unit, leave=leave, file=sys.stderr,
                disable=None if enabled else True, dynamic_ncols=True)


def emit(line: str) -> None:
    """Print one line to stdout, flushed, without tearing a bar drawn on the same terminal."""
    from tqdm import tqdm  # pylint: disable=import-outside-toplevel

    tqdm.write(line, file=sys.stdout)
    sys.stdout.flush()
