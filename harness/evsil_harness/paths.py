"""Where the evsil repository, its DBC and the built binaries are.

The harness needs three things of an evsil checkout: ``dbc/evsil.dbc`` (the
network), the built binaries ``evsil``, ``evsil-plant`` and ``evsil-ecu``
(``target/release``), and, for scenario paths, the checkout itself. They are
found in this order, the first that gives an answer wins:

the repository (:func:`root`)
    1. the pytest option ``--evsil-root DIR`` (or :func:`configure`);
    2. the environment variable ``EVSIL_ROOT``;
    3. the source tree this package sits in (``harness/evsil_harness`` of a
       checkout: the repository's own tests);
    4. the folder it was installed from (``pip install <repo>/harness``
       records it, PEP 610 ``direct_url.json``).

a binary (:func:`binary`)
    1. ``EVSIL_BIN`` / ``EVSIL_PLANT_BIN`` / ``EVSIL_ECU_BIN`` (one file each);
    2. the pytest option ``--evsil-bin DIR``, else ``EVSIL_BIN_DIR`` (then
       nowhere else);
    3. ``$CARGO_TARGET_DIR/release`` when set, then ``target/release`` and
       ``target/debug`` of the repository.

Whatever is missing raises :class:`HarnessError` saying what, where it was
looked for, and how to get it.
"""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import urllib.parse
import urllib.request

#: The distribution name in ``pip install`` / ``pip show``.
DIST_NAME = "evsil-harness"
#: Environment variables read here.
ENV_ROOT = "EVSIL_ROOT"
ENV_BIN_DIR = "EVSIL_BIN_DIR"
#: The binaries the bench runs, and the packages that build them.
BINARIES = {"evsil": "evsil", "evsil-plant": "evsil-plant-process", "evsil-ecu": "evsil-ecu-process"}
BUILD_HINT = "cargo build --release -p evsil -p evsil-plant-process -p evsil-ecu-process"

_DBC = pathlib.Path("dbc") / "evsil.dbc"

# Set by configure() (the pytest options); None: not given.
_configured: dict[str, pathlib.Path | None] = {"root": None, "bin_dir": None}


class HarnessError(RuntimeError):
    """The bench could not be set up: the message says what is missing and what to do."""


def configure(root: str | os.PathLike | None = None, bin_dir: str | os.PathLike | None = None) -> None:
    """Sets the repository and the binaries' folder explicitly (what ``--evsil-root`` / ``--evsil-bin`` do)."""
    _configured["root"] = pathlib.Path(root).expanduser().resolve() if root else None
    _configured["bin_dir"] = pathlib.Path(bin_dir).expanduser().resolve() if bin_dir else None


def _is_repo(d: pathlib.Path) -> bool:
    return (d / _DBC).is_file()


def _source_tree() -> pathlib.Path | None:
    """The checkout this file is in (harness/evsil_harness/paths.py), if it is one."""
    here = pathlib.Path(__file__).resolve()
    if len(here.parents) > 2 and _is_repo(here.parents[2]):
        return here.parents[2]
    return None


def _installed_from() -> pathlib.Path | None:
    """The checkout ``pip install`` took this package from (its ``direct_url.json``), if it still is one."""
    try:
        from importlib import metadata

        text = metadata.distribution(DIST_NAME).read_text("direct_url.json")
    except Exception:  # not installed, or installed without a record of where from
        return None
    if not text:
        return None
    try:
        url = json.loads(text).get("url", "")
    except (ValueError, AttributeError):
        return None
    if not url.startswith("file:"):
        return None
    d = pathlib.Path(urllib.request.url2pathname(urllib.parse.urlparse(url).path))
    for c in (d, *d.parents):
        if _is_repo(c):
            return c
    return None


def root_candidates():
    """Where the repository may be, in order of preference: ``(how, folder or None)``, each looked up
    only when asked for (the installed package's metadata is read last)."""
    env = os.environ.get(ENV_ROOT)
    yield "--evsil-root", _configured["root"]
    yield ENV_ROOT, pathlib.Path(env).expanduser().resolve() if env else None
    yield "the source tree of evsil_harness", _source_tree()
    yield "the folder evsil-harness was installed from", _installed_from()


def root_and_origin() -> tuple[pathlib.Path, str]:
    """The repository and how it was found. An explicit ``--evsil-root`` / ``EVSIL_ROOT`` that is not a
    checkout is an error, not a reason to look elsewhere."""
    for how, d in root_candidates():
        if d is None:
            continue
        if not _is_repo(d):
            raise HarnessError(f"{how} is {d}, which is not an evsil checkout: {d / _DBC} does not exist")
        return d, how
    raise HarnessError(
        "cannot find the evsil repository: give it with --evsil-root DIR (pytest) or EVSIL_ROOT=DIR; "
        f"looked at: the source tree of {pathlib.Path(__file__).resolve().parent} (not a checkout) and "
        f"the folder {DIST_NAME} was installed from (none recorded; `pip install <repo>/harness` "
        "records it)")


def root() -> pathlib.Path:
    """The evsil repository (see the module's doc for the order)."""
    return root_and_origin()[0]


def dbc_path() -> pathlib.Path:
    """The network definition, ``dbc/evsil.dbc`` of the repository."""
    return root() / _DBC


def faults_dir() -> pathlib.Path:
    """The fault scripts, ``scripts/faults`` of the repository."""
    return root() / "scripts" / "faults"


def bin_env(name: str) -> str:
    """The environment variable naming one binary: ``EVSIL_BIN``, ``EVSIL_PLANT_BIN``, ``EVSIL_ECU_BIN``."""
    return f"{name.upper().replace('-', '_')}_BIN"


def binary_candidates(name: str) -> list[pathlib.Path]:
    """Where ``name`` (``evsil``, ``evsil-plant``, ``evsil-ecu``) is looked for, in order."""
    out: list[pathlib.Path] = []
    env = os.environ.get(bin_env(name))
    if env:
        out.append(pathlib.Path(env).expanduser())
    bin_dir = _configured["bin_dir"] or (pathlib.Path(os.environ[ENV_BIN_DIR]).expanduser()
                                         if os.environ.get(ENV_BIN_DIR) else None)
    if bin_dir is not None:
        out.append(bin_dir / name)
        return out  # given explicitly: nowhere else
    target = os.environ.get("CARGO_TARGET_DIR")
    if target:
        out.append(pathlib.Path(target).expanduser() / "release" / name)
    try:
        r = root()
    except HarnessError:
        r = None
    if r is not None:
        out += [r / "target" / "release" / name, r / "target" / "debug" / name]
    return out


def binary(name: str) -> pathlib.Path:
    """A built binary of the workspace (see :func:`binary_candidates`); a clear error if none is there."""
    candidates = binary_candidates(name)
    for c in candidates:
        if c.is_file() and os.access(c, os.X_OK):
            return c
    try:
        where = f"in {root()}: "
    except HarnessError as e:
        where = f"({e}) "
    looked = ", ".join(str(c) for c in candidates) or "nowhere (no repository, no --evsil-bin)"
    raise HarnessError(
        f"{name} is not built: looked at {looked}; build it {where}`{BUILD_HINT}`, "
        f"or point to the binaries with --evsil-bin DIR / {ENV_BIN_DIR}=DIR (or {bin_env(name)}=FILE)")


def missing() -> list[str]:
    """What the bench needs and does not find (empty: everything is there)."""
    problems = []
    try:
        root()
    except HarnessError as e:
        return [str(e)]
    for name in BINARIES:
        try:
            binary(name)
        except HarnessError as e:
            problems.append(str(e))
    return problems


def which(tool: str) -> str | None:
    """A system tool on PATH, or None."""
    return shutil.which(tool)


def __getattr__(name: str):
    # ROOT, DBC_PATH, FAULTS_DIR of earlier versions: found when asked for, not at import.
    if name == "ROOT":
        return root()
    if name == "DBC_PATH":
        return dbc_path()
    if name == "FAULTS_DIR":
        return faults_dir()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
