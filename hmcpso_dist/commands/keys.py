"""`hmcpso keys generate DIR`: CURVE key pairs for a master and its workers (zmq.auth).

The layout of DIR, which `hmcpso-master --keys DIR` and `hmcpso-worker --keys DIR`
both read (docs/protocol.md, "CURVE keys")::

    DIR/master.key            the master's public key: every worker needs it
    DIR/master.key_secret     the master's secret key: the master only
    DIR/workers/NAME.key      each worker's public key: the master's allow-list
    DIR/NAME.key_secret       each worker's secret key: that worker only

The master admits only workers whose public key is in ``DIR/workers/*.key``;
a worker trusts only ``DIR/master.key``. To admit a worker made elsewhere, copy
its public ``.key`` file into the master's ``DIR/workers``. Secret files are
written readable by their owner only.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import click

from hmcpso_dist.errors import HmcpsoError

MASTER = "master"
DEFAULT_WORKER = "worker"
ALLOW_DIR = "workers"


def generate_keys(directory, worker_names=(DEFAULT_WORKER,), force: bool = False) -> list[Path]:
    """Write the master's and the workers' key pairs into ``directory``.

    Parameters
    ----------
    directory : str or Path
        Created when missing.
    worker_names : sequence of str
        One key pair per name (letters, digits, ``-`` and ``_``).
    force : bool
        Replace key files that exist (otherwise refuse: a new key locks out the old peers).

    Returns
    -------
    list of Path
        The files written.
    """
    import zmq.auth

    directory = Path(directory)
    names = list(dict.fromkeys(worker_names))
    for name in [MASTER, *names]:
        if not name or not all(c.isalnum() or c in "-_" for c in name):
            raise HmcpsoError(f"key name {name!r}: use letters, digits, '-' and '_' only")
    if MASTER in names:
        raise HmcpsoError(f"{directory}: a worker cannot be named {MASTER!r}")
    targets = [directory / f"{MASTER}.key", directory / f"{MASTER}.key_secret"]
    for name in names:
        targets += [directory / ALLOW_DIR / f"{name}.key", directory / f"{name}.key_secret"]
    existing = [p for p in targets if p.exists()]
    if existing and not force:
        raise HmcpsoError(f"{existing[0]}: a key is already there; pass --force to replace the keys in {directory}")
    (directory / ALLOW_DIR).mkdir(parents=True, exist_ok=True)
    written = []
    with tempfile.TemporaryDirectory(dir=directory, prefix=".keys-") as tmp:
        for name in [MASTER, *names]:
            public, secret = (Path(p) for p in zmq.auth.create_certificates(tmp, name))
            os.chmod(secret, 0o600)
            public_target = directory / (f"{name}.key" if name == MASTER else f"{ALLOW_DIR}/{name}.key")
            secret_target = directory / f"{name}.key_secret"
            os.replace(secret, secret_target)
            os.replace(public, public_target)
            written += [public_target, secret_target]
    return written


def _load(path: Path, want_secret: bool) -> tuple[bytes, bytes | None]:
    import zmq.auth

    if not path.is_file():
        raise HmcpsoError(f"{path}: key file not found (make keys with `hmcpso keys generate DIR`)")
    try:
        public, secret = zmq.auth.load_certificate(path)
    except (ValueError, OSError) as exc:
        raise HmcpsoError(f"{path}: not a ZeroMQ certificate ({exc})") from None
    if want_secret and not secret:
        raise HmcpsoError(f"{path}: holds no secret key")
    return public, secret


def master_keys(directory) -> tuple[bytes, bytes, set[bytes]]:
    """``(public, secret, allowed worker public keys)`` of a master from ``directory`` (z85 bytes).

    Raises
    ------
    HmcpsoError
        When a file is missing or malformed, or the allow-list is empty.
    """
    import zmq.auth

    directory = Path(directory)
    public, secret = _load(directory / f"{MASTER}.key_secret", want_secret=True)
    allow = directory / ALLOW_DIR
    if not allow.is_dir():
        raise HmcpsoError(f"{allow}: no allow-list folder of worker public keys (`hmcpso keys generate {directory}`)")
    try:
        allowed = set(zmq.auth.load_certificates(allow))
    except (ValueError, OSError) as exc:
        raise HmcpsoError(f"{allow}: cannot read the worker keys ({exc})") from None
    if not allowed:
        raise HmcpsoError(f"{allow}: holds no worker public key (*.key); no worker could join")
    return public, secret, allowed


def worker_keys(directory, name: str = DEFAULT_WORKER) -> tuple[bytes, bytes, bytes]:
    """``(public, secret, master public)`` of worker ``name`` from ``directory`` (z85 bytes)."""
    directory = Path(directory)
    public, secret = _load(directory / f"{name}.key_secret", want_secret=True)
    master_public, _ = _load(directory / f"{MASTER}.key", want_secret=False)
    return public, secret, master_public


@click.group("keys")
def command() -> None:
    """CURVE keys for hmcpso-master and hmcpso-worker."""


@command.command("generate")
@click.argument("directory", metavar="DIR", type=click.Path(file_okay=False))
@click.option("--worker", "workers", multiple=True, metavar="NAME",
              help=f"A worker key pair to make (repeatable; default one named {DEFAULT_WORKER!r}).")
@click.option("--force", is_flag=True, help="Replace existing key files.")
def generate(directory: str, workers: tuple[str, ...], force: bool) -> None:
    """Write master and worker key pairs into DIR.

    DIR/master.key and DIR/master.key_secret are the master's pair,
    DIR/workers/NAME.key the allow-list of worker public keys, DIR/NAME.key_secret
    each worker's secret. Give the master DIR (or all but the workers' secrets) and
    each worker master.key plus its own NAME.key_secret.
    """
    written = generate_keys(directory, workers or (DEFAULT_WORKER,), force=force)
    for path in written:
        click.echo(str(path))
