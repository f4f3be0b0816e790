"""What the installed commands share: argument types that refuse bad values up front, a help
formatter that shows the defaults, and ``command``, which turns a bad-input error into one line
and exit status 2 (``MANIP_DEBUG=1`` shows the traceback instead)."""

from __future__ import annotations

import argparse
import functools
import math
import os
import sys
from typing import Callable

from manip_env.errors import ManipEnvError

SEED_MAX = 2**32 - 1  # numpy's and Gymnasium's seeds


class HelpFormatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
    """The module docstring as written, and every option's default."""


def _number(kind: type, text: str, low: float, high: float, what: str, low_open: bool = False):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
    if not math.isfinite(value) or value < low or value > high or (low_open and value == low):
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
    return value


def seed(text: str) -> int:
    return _number(int, text, 0, SEED_MAX, f"a seed from 0 to {SEED_MAX}")


def positive_int(text: str) -> int:
    return _number(int, text, 1, 10**9, "a positive integer")


def nonnegative_int(text: str) -> int:
    return _number(int, text, 0, 10**9, "an integer >= 0")


def positive_float(text: str) -> float:
    return _number(float, text, 0.0, 1e9, "a positive number", low_open=True)


def nonnegative_float(text: str) -> float:
    return _number(float, text, 0.0, 1e9, "a number >= 0")


def probability(text: str) -> float:
    return _number(float, text, 0.0, 1.0, "a probability from 0 to 1")


def finite_float(text: str) -> float:
    return _number(float, text, -1e9, 1e9, "a finite number")


def check_output(flag: str, path, folder: bool = False) -> None:
    """Refuse, before any work, an output path that cannot be written: one under a file, or (for
    a file) an existing folder, (for a ``folder``) an existing file; the message names the flag."""
    from pathlib import Path

    if path is None:
        return
    path = Path(path)
    for parent in path.parents:
        if parent.exists() and not parent.is_dir():
            raise ManipEnvError(f"{flag} {path}: {parent} is a file, not a folder")
    if path.exists() and path.is_dir() != folder:
        raise ManipEnvError(f"{flag} {path} is {'a file' if folder else 'a folder'}; it names "
                            f"{'a folder' if folder else 'a file'} to write")


BAD_INPUT = (ManipEnvError, OSError)  # OSError: a missing, unwritable or clashing file or folder, a refused connection


def command(main: Callable) -> Callable:
    """A command's ``main(argv)``: bad input (a manip_env error, a missing or unwritable file,
    Gymnasium's own errors) ends with one line on stderr and exit status 2; Ctrl-C with 130."""

    @functools.wraps(main)
    def run(argv: list[str] | None = None):
        import gymnasium as gym

        try:
            return main(argv)
        except BAD_INPUT + (gym.error.Error,) as exc:
            if os.environ.get("MANIP_DEBUG"):
                raise
            prog = os.path.basename(sys.argv[0]) if argv is None else main.__module__
            print(f"{prog}: error: {exc} (MANIP_DEBUG=1 shows the traceback)", file=sys.stderr)
            raise SystemExit(2) from None
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            raise SystemExit(130) from None

    return run


def add_camera_arguments(ap: argparse.ArgumentParser) -> None:
    """--obs-mode, --cameras, --image-size: the env's camera observations (``PandaEnv``'s options)."""
    from manip_env.sensors import CAMERAS, OBS_MODES

    ap.add_argument("--obs-mode", default="state", choices=OBS_MODES,
                    help="the observation: the state, or images of --cameras beside the proprioception")
    ap.add_argument("--cameras", nargs="+", default=["front", "wrist"], choices=CAMERAS,
                    help="the image modes' cameras")
    ap.add_argument("--image-size", type=positive_int, default=84, metavar="PX", help="the images' side")


def camera_options(args: argparse.Namespace) -> dict:
    """The env options of ``add_camera_arguments``' flags (none for the state)."""
    if args.obs_mode == "state":
        return {}
    return {"obs_mode": args.obs_mode, "cameras": tuple(args.cameras), "image_size": args.image_size}


def camera_flags(obs_mode: str, cameras, image_size: int) -> str:
    """The command-line flags of an env's camera settings (none for the state)."""
    if obs_mode == "state":
        return "--obs-mode state"
    return f"--obs-mode {obs_mode} --cameras {' '.join(cameras)} --image-size {image_size}"


FLAG_OPTIONS = {"control_mode": "--control-mode", "object_shape": "--object-shape", "obs_mode": "--obs-mode",
                "cameras": "--cameras", "image_size": "--image-size", "max_joint_delta": "--max-joint-delta",
                "max_episode_steps": "--max-episode-steps"}  # settings a command takes as flags of their own


def parse_options(items: list[str], flags: dict[str, str] = FLAG_OPTIONS) -> dict:
    """``KEY=VALUE`` strings as keyword options, the values read as YAML (3, 0.1, [0.1, 0.2], true);
    a key that has a flag of its own (``flags``) is refused, naming the flag."""
    import yaml

    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ManipEnvError(f"--option {item!r}: expected KEY=VALUE, e.g. n_objects=3")
        if key in flags:
            raise ManipEnvError(f"--option {item!r}: {key} has a flag of its own, use {flags[key]} {value}")
        out[key] = yaml.safe_load(value)
        if isinstance(out[key], list):
            out[key] = tuple(out[key])
    return out
