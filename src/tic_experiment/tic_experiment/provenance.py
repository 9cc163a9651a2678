"""Where a trial result came from: the code, the configuration and the seed.

Every trial JSON carries the commit it was run at (`git describe`, with a dirty flag), a *code
version* and a *configuration hash*. The code version identifies the content of the code, not the
commit: the git tree of `src/` at HEAD, plus a digest of the uncommitted changes below `src/` when
there are any. So committing the results (docs/results, README) does not make them stale, while any
change to a module, an object file or a calibration file does. The configuration hash covers
everything that decides a trial's result: backend, object, strategy, additions, seed, the rollout and
learner settings, the object's files, the code version and the numerical libraries' versions.
A resumed experiment recomputes the hash of each planned trial and refuses a JSON whose hash differs.
"""

from __future__ import annotations

import functools
import hashlib
import json
import subprocess
from dataclasses import dataclass
from pathlib import Path

SRC = Path(__file__).resolve().parents[2]  # .../src (symlink-installed: resolve() leads to the source tree)


@dataclass(frozen=True)
class CodeVersion:
    commit: str  # `git describe --always --abbrev=12`, "-dirty" appended when `dirty`; "unknown" outside a git checkout
    sha: str  # full commit hash, or ""
    dirty: bool  # uncommitted changes below src/
    version: str  # content identity of the code: "tree:<src tree>[+diff:<digest>]" or "files:<digest>"


def _git(*args: str) -> str:
    return subprocess.run(["git", "-C", str(SRC), *args], capture_output=True, text=True, check=True,
                          timeout=30).stdout


def _digest(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@functools.lru_cache(maxsize=1)
def code_version() -> CodeVersion:
    """The code this process runs (computed once per process)."""
    try:
        sha = _git("rev-parse", "HEAD").strip()
        top = Path(_git("rev-parse", "--show-toplevel").strip())
        rel = SRC.relative_to(top).as_posix()
        tree = _git("rev-parse", f"HEAD:{rel}").strip()
        status = _git("status", "--porcelain", "--untracked-files=all", "--", ".")
        version = f"tree:{tree[:16]}"
        if status.strip():
            # Uncommitted edits and new files below src/ (ignored files such as __pycache__ excluded).
            h = hashlib.sha256(_git("diff", "HEAD", "--binary", "--", ".").encode())
            for name in sorted(_git("ls-files", "--others", "--exclude-standard", "--", ".").split("\n")):
                if name:
                    h.update(name.encode() + b"\0" + (SRC / name).read_bytes())
            version += f"+diff:{h.hexdigest()[:16]}"
        # "-dirty" by the same rule as the flag (changes below src/), not git's (any file): an
        # experiment's own docs/results files made its later trials "-dirty" on clean code.
        describe = _git("describe", "--always", "--abbrev=12").strip() + ("-dirty" if status.strip() else "")
        return CodeVersion(describe, sha, bool(status.strip()), version)
    except (OSError, subprocess.SubprocessError, ValueError):
        # Not a git checkout (an installed copy): the content of the Python sources identifies it.
        h = hashlib.sha256()
        for path in sorted(SRC.glob("*/*/*.py")):
            h.update(path.relative_to(SRC).as_posix().encode() + b"\0" + path.read_bytes())
        return CodeVersion("unknown", "", False, f"files:{h.hexdigest()[:16]}")


def library_versions() -> dict:
    """The numerical libraries whose versions can change a result (BLAS-backed numpy, scipy's
    optimiser, OpenCV's marker detector), and which moment-matching kernel tic_pilco runs: its numpy
    path and the compiled library agree only to round-off, and round-off moves single trials (README,
    Table I), so a run without the library (a worktree where setup.sh never compiled it, a machine
    without gcc) is a configuration of its own, not a resumable part of one with it."""
    import cv2
    import numpy
    import scipy

    from tic_pilco.native_kernel import Backend, build_isa, resolve_backend

    backend = resolve_backend()
    return {"numpy": numpy.__version__, "scipy": scipy.__version__, "opencv": cv2.__version__,
            "tic_pilco_kernel": backend.value,
            # the vector width the kernel was built for and the one numpy's and OpenBLAS's own dispatch
            # pick on this CPU: both set the order of sums, so two machines that differ in them (an
            # AVX-512 host and an AVX2 one) give other round-off, and other single trials (docs/experiment.md)
            "tic_pilco_kernel_isa": build_isa() if backend is Backend.COMPILED else "none",
            "cpu_isa": cpu_isa_level()}


def cpu_isa_level(cpuinfo: str | None = None) -> str:
    """This CPU's x86-64 micro-architecture level (v4: AVX-512 F/BW/DQ/VL, v3: AVX2 and FMA, v2: SSE4.2
    and POPCNT), read from /proc/cpuinfo's flags as scripts/setup.sh does; the machine name elsewhere."""
    import platform

    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return platform.machine() or "unknown"
    flags = set()
    for line in cpuinfo.splitlines():
        if line.startswith("flags"):
            flags = set(line.partition(":")[2].split())
            break
    if not flags:
        return platform.machine() or "unknown"
    if {"avx512f", "avx512bw", "avx512dq", "avx512vl"} <= flags:
        return "x86-64-v4"
    if {"avx2", "fma"} <= flags:
        return "x86-64-v3"
    if {"sse4_2", "popcnt"} <= flags:
        return "x86-64-v2"
    return "x86-64"


def file_digest(path: Path) -> str:
    return _digest(Path(path).read_bytes())[:16]


def config_hash(config: dict) -> str:
    """A digest of a JSON-able configuration, independent of key order."""
    return _digest(json.dumps(config, sort_keys=True, separators=(",", ":")).encode())[:16]


def differences(old: dict, new: dict, prefix: str = "") -> list[str]:
    """The keys whose values differ between two configurations, dotted ("settings.horizon")."""
    keys = sorted(set(old) | set(new))
    out = []
    for key in keys:
        a, b = old.get(key, "<missing>"), new.get(key, "<missing>")
        if isinstance(a, dict) and isinstance(b, dict):
            out += differences(a, b, f"{prefix}{key}.")
        elif a != b:
            out.append(f"{prefix}{key}: {a!r} -> {b!r}")
    return out
