"""Checkpoints: a service's state in a local file, so that a process restarted after a
crash (or a SIGKILL) picks up where the dead one was instead of starting the mission over.

One file per service process, `<state folder>/<name>.ckpt` (`coordinator.ckpt`,
`vehicle-sim-1.ckpt`, ...), written atomically: a temporary file in the same folder, then
a rename over the old one, so a kill at any instant leaves the previous checkpoint or the
new one, never half of one. Not fsynced by default: what a killed process wrote survives
it in the page cache, and services checkpoint up to tens of times a wall second at x20
(fsync cost ~5 ms a file here); `fsync=True` makes each one durable against power loss.
Layout: the magic `SMCCKPT` and the format version (one byte), the CRC-32 of the body
(4 bytes, big-endian), then the body, msgpack (msgspec) of `{role, mission, run, t,
restarts, data}`; numpy arrays travel as a msgpack extension (dtype, shape, raw bytes),
so they come back bit for bit.

A checkpoint is restored only if it is of the same process (role and id), the same mission
(name) and the same run of it (`run`: the start time the launcher announced), so a state
folder kept across missions (`/var/lib/smc/state`) never leaks one mission into the next.
Anything else, a missing file, another mission, another format version, a torn or corrupt
file, is one logged line and a clean start, never a crash.

Where the bytes live is a store's business (`read()`, `write()`): `FileStore`, the file
above; `MemoryStore`, an entry in a dict that outlives the process, which the in-process
simulator owns so that a node's checkpoint survives its kill. Both go through the same
encoding, CRC and validation in `Checkpoints`.
"""

from __future__ import annotations

import logging
import os
import struct
import tempfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

VERSION = 1
MAGIC = b"SMCCKPT" + bytes([VERSION])
_HEADER = struct.Struct(">8sI")  # magic + version, CRC-32 of the body
_NDARRAY = 1  # msgpack extension code of a numpy array


@dataclass
class Restored:
    """What a restart gets back: the mission time of the checkpoint and its data."""

    t: float
    data: dict[str, Any]
    restarts: int  # how many times this process had been restarted when it was saved


class Checkpoints:
    """The checkpoint of one service process in one mission.

    `folder` is the state folder (the file `<folder>/<name>.ckpt`), or a dict of bytes by
    name that outlives the process (the in-process simulator's: a `MemoryStore`).
    `run` identifies the mission's run (the announced start, set by the node at the go);
    until it is set nothing is saved or restored. `restarts` counts this process's
    restarts in the run: 0 until a checkpoint is restored, then one more than it said
    (services seed their random generators with it, so a restart does not replay draws).
    """

    def __init__(self, folder, name: str, role: str, mission: str,
                 log: logging.Logger | None = None, fsync: bool = False):
        self.store: FileStore | MemoryStore = (
            MemoryStore(folder, name) if isinstance(folder, dict)
            else FileStore(Path(folder) / f"{name}.ckpt", fsync))
        self.role = role
        self.mission = mission
        self.run: float | None = None
        self.restarts = 0
        self.log = log or logging.getLogger(f"smc.runtime.checkpoint.{name}")
        self.saved = 0  # checkpoints written by this process
        self._warned = False
        self._enc = msgspec.msgpack.Encoder(enc_hook=_enc_hook)
        self._dec = msgspec.msgpack.Decoder(ext_hook=_ext_hook)

    @property
    def path(self) -> Path | None:
        """The checkpoint file (None in memory)."""
        return self.store.path if isinstance(self.store, FileStore) else None

    def save(self, t: float, data: dict[str, Any]) -> bool:
        """Write the checkpoint atomically; False (and a warning) if it could not be."""
        if self.run is None:
            return False
        body = self._enc.encode({"role": self.role, "mission": self.mission, "run": self.run,
                                 "t": float(t), "restarts": self.restarts, "data": data})
        try:
            self.store.write(_HEADER.pack(MAGIC, zlib.crc32(body)) + body)
        except OSError as e:
            if not self._warned:  # say it once, then keep trying quietly
                self.log.warning("cannot write checkpoint %s: %s (the service runs on, "
                                 "a restart would start clean)", self.store.where, e)
                self._warned = True
            return False
        self.saved += 1
        return True

    def load(self) -> Restored | None:
        """This process's checkpoint of this run, or None (logged) for a clean start."""
        if self.run is None:
            return None
        where = self.store.where
        try:
            raw = self.store.read()
        except OSError as e:
            self.log.warning("cannot read checkpoint %s (%s): clean start", where, e)
            return None
        if raw is None:
            return None
        why, env = self._parse(raw)
        if env is None:
            self.log.warning("checkpoint %s %s: clean start", where, why)
            return None
        if (env.get("role"), env.get("mission"), env.get("run")) != \
                (self.role, self.mission, self.run):
            self.log.info("checkpoint %s is of another mission or run (%s %s, start %s): "
                          "clean start", where, env.get("role"), env.get("mission"),
                          env.get("run"))
            return None
        self.restarts = env["restarts"] + 1
        return Restored(float(env["t"]), env["data"], self.restarts - 1)

    def _parse(self, raw: bytes) -> tuple[str, dict | None]:
        if len(raw) < _HEADER.size:
            return "is truncated", None
        magic, crc = _HEADER.unpack_from(raw)
        if magic[:7] != MAGIC[:7]:
            return "is not a checkpoint", None
        if magic != MAGIC:
            return f"has format version {magic[7]}, expected {VERSION}", None
        body = raw[_HEADER.size:]
        if zlib.crc32(body) != crc:
            return "is corrupt (CRC mismatch)", None
        try:
            env = self._dec.decode(body)
        except (msgspec.DecodeError, ValueError, TypeError) as e:
            return f"cannot be decoded ({e})", None
        if not isinstance(env, dict) or not isinstance(env.get("data"), dict) \
                or not isinstance(env.get("t"), (int, float)) \
                or not isinstance(env.get("restarts"), int):
            return "has an unexpected layout", None
        return "", env


class FileStore:
    """A checkpoint file, replaced atomically (`write_atomic`)."""

    def __init__(self, path: Path, fsync: bool = False):
        self.path = path
        self.fsync = fsync
        self.where = str(path)

    def read(self) -> bytes | None:
        """The file's bytes, None if there is none (OSError if it cannot be read)."""
        try:
            return self.path.read_bytes()
        except FileNotFoundError:
            return None

    def write(self, data: bytes) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        write_atomic(self.path, data, self.fsync)


class MemoryStore:
    """A checkpoint as bytes under its name in `blobs`, a dict that outlives the process
    (the in-process simulator's), so that it survives the process's kill. A write replaces
    the entry whole, as the file's rename does."""

    def __init__(self, blobs: dict[str, bytes], name: str):
        self.blobs = blobs
        self.name = name
        self.where = f"memory:{name}"

    def read(self) -> bytes | None:
        return self.blobs.get(self.name)

    def write(self, data: bytes) -> None:
        self.blobs[self.name] = data


def write_atomic(path: Path, data: bytes, fsync: bool = True) -> None:
    """Replace `path` by `data` so that a crash leaves the old file or the new, whole."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def array(value, shape: tuple[int, ...] | None = None, dtype=float) -> np.ndarray:
    """A restored array, checked (ValueError) against the shape the service expects."""
    a = np.asarray(value, dtype=dtype)
    if shape is not None and a.shape != shape:
        raise ValueError(f"expected an array of shape {shape}, got {a.shape}")
    return a


# -- encoding -------------------------------------------------------------------------------
def _enc_hook(obj):
    if isinstance(obj, np.ndarray):
        a = np.ascontiguousarray(obj)
        return msgspec.msgpack.Ext(_NDARRAY, msgspec.msgpack.encode(
            [a.dtype.str, list(a.shape), a.tobytes()]))
    if isinstance(obj, np.generic):
        return obj.item()
    raise NotImplementedError(f"cannot checkpoint a {type(obj).__name__}")


def _ext_hook(code: int, data: memoryview):
    if code != _NDARRAY:
        raise ValueError(f"unknown extension {code}")
    dtype, shape, raw = msgspec.msgpack.decode(data)
    dt = np.dtype(dtype)
    if dt.hasobject:
        raise ValueError("object arrays are not restored")
    return np.frombuffer(raw, dtype=dt).reshape(shape).copy()
