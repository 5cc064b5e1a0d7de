"""What every subcommand of ``lqgobs`` shares: the parser class, the checks of its flags (each
error names the flag) and the loading of a scenario argument."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from tqdm import tqdm

from ..errors import LQGObsError
from ..scenario import check_setting, shown

#: Largest seed: Drake's ``RandomGenerator`` takes a 32-bit unsigned seed (it silently
#: truncates larger ones, so 2**32 would repeat seed 0).
SEED_MAX = 2**32 - 1


SEED_HELP = "0 <= N < 2**32 (Drake's random generator takes a 32-bit unsigned seed)"


OUTPUT_NOTE = (
    "output files: every output path is checked before any work starts; its directory must "
    "already exist (missing directories are not created), and files are written atomically "
    "(nothing half-written is left behind). An output path that is a symbolic link or a "
    "special file (a FIFO, a device) is refused, not replaced by a regular file. JSON output "
    "is strict: inf and nan are written as null."
)


#: Seconds without progress after which the run reports a stall (``run_scenario``'s
#: ``stall_seconds``); ``--stop-on-stall`` must be at least this.
STALL_SECONDS = 3.0


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose usage errors are one line and exit code 2."""

    def error(self, message):  # one line and exit code 2, as for every bad input
        command = self.prog.removeprefix("lqgobs").strip()
        self.exit(2, f"lqgobs: error: {command + ': ' if command else ''}{message}\n")


def progress_bar(total: float, desc: str, unit: str = "s"):
    """A tqdm bar of ``total`` ``unit`` (hidden when stderr is not a terminal)."""
    return tqdm(
        total=total,
        desc=desc,
        unit=unit,
        leave=False,
        disable=None,
        bar_format="{l_bar}{bar}| {n:.1f}/{total:.1f} {unit}",
    )


# -- validation of the flags (before any work) -----------------------------------------------
def check_out(path: str | None, suffix: str, flag: str) -> Path | None:
    """``files.check_output_path`` for an optional flag."""
    if path is None:
        return None
    from ..files import check_output_path

    return check_output_path(path, suffix=suffix, flag=flag)


def write_json(path: Path | None, data, what: str) -> None:
    """Write ``data`` as strict JSON to a checked output ``path`` (``check_out``) and say so,
    ``"<what> written to <path>"``; nothing when ``path`` is None."""
    if path is None:
        return
    from ..files import write_json_atomically

    write_json_atomically(path, data)
    print(f"{what} written to {path}")


def check_seed(seed: int, flag: str = "--seed", *, count: int = 1, runs: str = "") -> int:
    """Refuse a seed outside [0, SEED_MAX], or ``count`` consecutive seeds (``runs`` names
    them in the message) that leave it."""
    if not 0 <= seed <= SEED_MAX:
        raise LQGObsError(
            f"{flag} must be an integer in [0, {SEED_MAX}] (Drake's random generator takes a "
            f"32-bit unsigned seed), got {seed}"
        )
    last = seed + count - 1
    if last > SEED_MAX:
        raise LQGObsError(
            f"{flag} {seed} with {runs or f'{count} runs'} needs seeds up to {last}, beyond "
            f"the largest seed {SEED_MAX}"
        )
    return seed


def check_probability(p: float | None, flag: str = "--p") -> float | None:
    """A ``--p`` flag by the scenario's rule (``scenario.check_setting``); None if not given."""
    return None if p is None else check_setting("p", p, flag)


def check_noise_scale(scale: float | None, flag: str = "--noise-scale") -> float | None:
    """A ``--noise-scale`` flag by the scenario's rule; None if not given."""
    return None if scale is None else check_setting("noise_scale", scale, flag)


def check_duration(duration: float | None, flag: str = "--duration") -> float | None:
    """A ``--duration`` flag by the scenario's rule; None if not given."""
    return None if duration is None else check_setting("duration", duration, flag)


def check_stop_on_stall(seconds: float | None, flag: str = "--stop-on-stall") -> float | None:
    if seconds is not None and not (math.isfinite(seconds) and seconds >= STALL_SECONDS):
        raise LQGObsError(
            f"{flag} must be >= {STALL_SECONDS:g} s (a stall is seen after {STALL_SECONDS:g} s "
            f"without progress), got {shown(seconds)}"
        )
    return seconds
