"""The `dcmg` binary as a worker sees it: where it is, what it supports, how to call it.

A worker finds the binary, in this order: the environment variable `DCMG` (a path), then
`target/release/dcmg` of the repository this package lives in (a shared filesystem or an
image that carries the checkout), then `dcmg` on PATH. The client never sends a path.
"""

from __future__ import annotations

import functools
import os
import pathlib
import shutil
import subprocess
from typing import Sequence

REPO = pathlib.Path(__file__).resolve().parents[1]


class DcmgError(RuntimeError):
    """A `dcmg` command failed; the message carries the command and its stderr's tail."""


def locate() -> pathlib.Path:
    """The binary this process uses (see the module doc); raises DcmgError if none."""
    env = os.environ.get("DCMG")
    if env:
        path = pathlib.Path(env)
        if not (path.is_file() and os.access(path, os.X_OK)):
            raise DcmgError(f"DCMG={env} is not an executable file")
        return path
    built = REPO / "target" / "release" / "dcmg"
    if built.is_file() and os.access(built, os.X_OK):
        return built
    found = shutil.which("dcmg")
    if found:
        return pathlib.Path(found)
    raise DcmgError(f"no dcmg binary: set DCMG, build {built}, or put dcmg on PATH")


def run(args: Sequence[str], timeout: float | None = None) -> subprocess.CompletedProcess:
    """Run `dcmg *args`; raise DcmgError with the last stderr lines on a non-zero exit."""
    exe = locate()
    try:
        proc = subprocess.run([str(exe), *map(str, args)], capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        raise DcmgError(f"dcmg {' '.join(map(str, args))}: no answer in {timeout} s") from exc
    if proc.returncode != 0:
        tail = " | ".join(line for line in proc.stderr.strip().splitlines()[-3:])
        raise DcmgError(f"dcmg {args[0]} exited with {proc.returncode}: {tail}")
    return proc


@functools.lru_cache(maxsize=8)
def _help(exe: str, command: str) -> str:
    return subprocess.run([exe, command, "--help"], capture_output=True, text=True).stdout


def supports(command: str, flag: str) -> bool:
    """Whether `dcmg <command> --help` lists `flag` (e.g. `synthesize`, `--envelope`)."""
    text = _help(str(locate()), command)
    return any(tok.strip(",[]=<>") == flag for tok in text.split())


@functools.lru_cache(maxsize=8)
def _version(exe: str) -> str:
    return subprocess.run([exe, "--version"], capture_output=True, text=True).stdout.strip()


def version() -> str:
    """`dcmg --version` of the binary this process uses."""
    return _version(str(locate()))
