"""Example databases of a hunt: a directory, Redis (served here by fakeredis), the entries a
cluster slice carries, and a developer replaying a team's corpus read-only."""

from __future__ import annotations

from datetime import timedelta

import pytest
from hypothesis.database import (
    DirectoryBasedExampleDatabase,
    InMemoryExampleDatabase,
    MultiplexedDatabase,
    ReadOnlyDatabase,
)

from rdverify.campaign import database
from rdverify.campaign.database import (
    REDIS_EXPIRY,
    describe,
    entries_for,
    load,
    open_database,
    prepare,
    store_changes,
)
from rdverify.cli import main
from rdverify.core.errors import InvalidInput

redis = pytest.importorskip("redis")
fakeredis = pytest.importorskip("fakeredis")
KEY = b"rdverify:some-property"


@pytest.fixture
def fake_redis(monkeypatch):
    """``redis://`` URLs reach one in-process fakeredis server."""
    server = fakeredis.FakeServer()
    monkeypatch.setattr(redis.Redis, "from_url", classmethod(lambda cls, url, **kw: fakeredis.FakeRedis(
        server=server)))
    return server


def test_a_directory_database(tmp_path) -> None:
    spec = prepare(tmp_path / "db")
    assert (tmp_path / "db").is_dir() and isinstance(open_database(spec), DirectoryBasedExampleDatabase)
    (tmp_path / "file").touch()
    with pytest.raises(InvalidInput, match="not a directory"):
        prepare(tmp_path / "file")


def test_a_redis_database_keeps_a_corpus_longer_than_hypothesis_does(fake_redis) -> None:
    db = open_database("redis://localhost:6379/0")
    from hypothesis.extra.redis import RedisExampleDatabase

    assert isinstance(db, RedisExampleDatabase)
    assert REDIS_EXPIRY > timedelta(days=8)  # Hypothesis's default expiry
    db.save(KEY, b"\x01\x02")
    assert list(db.fetch(KEY)) == [b"\x01\x02"]
    ttl = db.redis.ttl(b"hypothesis-example:" + KEY)
    assert ttl > timedelta(days=8).total_seconds(), ttl
    assert prepare("redis://localhost:6379/0") == "redis://localhost:6379/0"


def test_an_unreachable_redis_is_bad_input(tmp_path, capsys) -> None:
    with pytest.raises(InvalidInput, match="cannot reach the server"):
        open_database("redis://127.0.0.1:1/0")
    with pytest.raises(SystemExit) as exc:
        main(["hunt", "--database", "redis://user:secret@127.0.0.1:1/0", "--time", "5",
              "--reports-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.startswith("rdverify: error: --database redis://***@127.0.0.1:1/0")
    assert len(err.splitlines()) == 1 and "secret" not in err


def test_describe_hides_a_password() -> None:
    assert describe("redis://:pw@host:6379/2") == "redis://***@host:6379/2"
    assert describe("redis://host:6379/2") == "redis://host:6379/2"
    assert describe("/some/dir") == "/some/dir"


def test_the_entries_a_slice_carries_and_what_comes_back() -> None:
    """The coordinator sends what it stores for a key (and .secondary, .pareto); it saves what the
    slice added and deletes what the slice dropped, leaving other slices' additions alone."""
    db = InMemoryExampleDatabase()
    db.save(KEY, b"a")
    db.save(KEY, b"b")
    db.save(KEY + b".secondary", b"s")
    db.save(b"rdverify:other", b"x")
    sent = entries_for(db, KEY)
    assert sent == {KEY: [b"a", b"b"], KEY + b".secondary": [b"s"], KEY + b".pareto": []}
    slice_db = load(sent)
    assert entries_for(slice_db, KEY) == sent
    slice_db.delete(KEY, b"a")  # a shrink replaced it ...
    slice_db.save(KEY, b"c")  # ... by a smaller one
    db.save(KEY, b"from-another-slice")
    returned = {k: sorted(slice_db.fetch(k)) for k in sent}
    assert store_changes(db, sent, returned) == (1, 1)
    assert sorted(db.fetch(KEY)) == [b"b", b"c", b"from-another-slice"]
    assert list(db.fetch(b"rdverify:other")) == [b"x"]


def test_replaying_a_teams_corpus_read_only(fake_redis, tmp_path) -> None:
    """docs/scaling.md: MultiplexedDatabase(local, ReadOnlyDatabase(shared)) reads both, writes local."""
    shared = open_database("redis://localhost:6379/0")
    shared.save(KEY, b"team")
    local = DirectoryBasedExampleDatabase(tmp_path / "mine")
    db = MultiplexedDatabase(local, ReadOnlyDatabase(shared))
    assert list(db.fetch(KEY)) == [b"team"]
    db.save(KEY, b"mine")
    assert sorted(db.fetch(KEY)) == [b"mine", b"team"]
    assert list(shared.fetch(KEY)) == [b"team"] and list(local.fetch(KEY)) == [b"mine"]


def test_redis_needs_its_extra(monkeypatch) -> None:
    import builtins

    real = builtins.__import__

    def no_redis(name, *args, **kwargs):
        if name == "redis":
            raise ImportError(name)
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_redis)
    with pytest.raises(InvalidInput, match=r"rdverify\[redis\]"):
        database.open_database("redis://localhost:6379/0")
