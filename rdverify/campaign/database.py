"""The example database of a hunt: a directory or Redis, and the entries a time slice carries.

``--database DIR`` is Hypothesis's ``DirectoryBasedExampleDatabase`` (every fork-pool worker
opens the same directory); ``--database redis://HOST:PORT/N`` is
``hypothesis.extra.redis.RedisExampleDatabase`` (the ``redis`` extra), shared by every machine
that reaches the server, with :data:`REDIS_EXPIRY` instead of Hypothesis's 8 days so that a team's
corpus outlives a quiet week.  On a Dask cluster only the coordinator opens the database: it sends
each slice the entries stored for its property (:func:`entries_for`) and stores what the slice
sends back (:func:`store_changes`), so the workers need neither a shared filesystem nor the server.
Only Hypothesis's public database API is used.
"""

from __future__ import annotations

import os
from datetime import timedelta
from pathlib import Path
from typing import TYPE_CHECKING

from rdverify.core.errors import InvalidInput
from rdverify.core.io import ensure_dir

if TYPE_CHECKING:
    from hypothesis.database import ExampleDatabase

REDIS_SCHEMES = ("redis://", "rediss://", "unix://")
REDIS_EXPIRY = timedelta(days=365)
"""How long Redis keeps a property's entries after their last use (Hypothesis's default: 8 days)."""
SUFFIXES = (b"", b".secondary", b".pareto")
"""The keys Hypothesis stores a test's examples under: its key, ``.secondary`` and ``.pareto``."""

Entries = dict[bytes, list[bytes]]
"""A property's stored examples: database key -> the values (choice sequences) under it."""


def is_redis(spec: str | os.PathLike[str]) -> bool:
    """Does ``spec`` name a Redis server (``redis://HOST:PORT/N``) rather than a directory?"""
    return str(spec).startswith(REDIS_SCHEMES)


def describe(spec: str | os.PathLike[str]) -> str:
    """``spec`` as the summary records it: a Redis URL without its password, or the directory."""
    text = str(spec)
    if is_redis(text) and "@" in text:
        scheme, rest = text.split("://", 1)
        return f"{scheme}://***@{rest.rsplit('@', 1)[1]}"
    return text


def prepare(spec: str | os.PathLike[str]) -> str:
    """Check a ``--database`` value before a hunt starts (create the directory, reach the server);
    returns the spec the workers open.  :class:`InvalidInput` when it cannot be used."""
    if is_redis(spec):
        open_database(spec)  # reaches the server, or says why not
        return str(spec)
    return str(ensure_dir(spec, "example database"))


def open_database(spec: str | os.PathLike[str]) -> ExampleDatabase:
    """The Hypothesis example database ``spec`` names (a directory, or a Redis URL)."""
    if not is_redis(spec):
        from hypothesis.database import DirectoryBasedExampleDatabase

        return DirectoryBasedExampleDatabase(Path(spec))
    try:
        import redis
        from hypothesis.extra.redis import RedisExampleDatabase
    except ImportError:
        raise InvalidInput(f"--database {describe(spec)}: needs the redis extra "
                           "(pip install \"rdverify[redis]\")") from None
    try:
        client = redis.Redis.from_url(str(spec))
        client.ping()
    except (ValueError, redis.RedisError) as exc:
        raise InvalidInput(f"--database {describe(spec)}: cannot reach the server ({exc})") from None
    return RedisExampleDatabase(client, expire_after=REDIS_EXPIRY)


def keys_of(key: bytes) -> tuple[bytes, ...]:
    """Every database key Hypothesis uses for the test whose key is ``key``."""
    return tuple(key + s for s in SUFFIXES)


def entries_for(db: ExampleDatabase, key: bytes) -> Entries:
    """What ``db`` stores for the test whose key is ``key`` (rdverify.suite.runner.database_key):
    the entries a cluster slice is sent."""
    return {k: sorted(db.fetch(k)) for k in keys_of(key)}


def load(entries: Entries) -> ExampleDatabase:
    """An in-memory database holding ``entries`` (a cluster slice's own database)."""
    from hypothesis.database import InMemoryExampleDatabase

    db = InMemoryExampleDatabase()
    for k, values in entries.items():
        for v in values:
            db.save(k, v)
    return db


def store_changes(db: ExampleDatabase, sent: Entries, returned: Entries) -> tuple[int, int]:
    """Apply to ``db`` what a slice did to the entries it was ``sent``: save the values it
    ``returned`` that are new, delete the sent ones it dropped (a shrink replaced them).  Values
    other slices stored meanwhile are left alone.  Returns (saved, deleted)."""
    saved = deleted = 0
    for k, values in returned.items():
        before = set(sent.get(k, ()))
        for v in values:
            if v not in before:
                db.save(k, v)
                saved += 1
        for v in before - set(values):
            db.delete(k, v)
            deleted += 1
    return saved, deleted
