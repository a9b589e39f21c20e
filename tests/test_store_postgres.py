"""The same store against a real PostgreSQL server on loopback."""

import pytest
from sqlalchemy import text

from conftest import make_records
from smolmamba_cli.results.csvio import import_csv, write_csv
from smolmamba_cli.results.store import Store, current_revision, head_revision


@pytest.fixture
def pg(postgres_url):
    store = Store(postgres_url)
    yield store
    with store.engine.begin() as c:
        c.execute(text("TRUNCATE rollouts, runs, info RESTART IDENTITY CASCADE"))
    store.close()


def test_postgres_upgrades_and_stores(pg):
    assert current_revision(pg.engine) == head_revision()
    run = pg.ensure_run("M1", 0, mixer="mamba", config={"chunk": 50})
    assert pg.add_rollout(run.id, suite="libero_object", task_id=1, horizon=50, trial=0, success=True)
    assert not pg.add_rollout(run.id, suite="libero_object", task_id=1, horizon=50, trial=0, success=False)
    assert pg.done_keys(run.id) == {("libero_object", 1, 50, 0)}
    assert pg.find_run("M1", 0).config == {"chunk": 50}


def test_postgres_import_is_one_transaction(pg, tmp_path):
    pg.add_records(make_records(trials=(0,)))
    path = tmp_path / "x.csv"
    with open(path, "w") as f:
        write_csv(make_records(trials=(0, 1)), f)  # trial 0 clashes with the stored rows
    with pytest.raises(Exception, match="already in the database"):
        import_csv(pg, path)
    assert len(pg.records()) == 2
    with open(path, "w") as f:
        write_csv(make_records(trials=(1, 2)), f)
    assert import_csv(pg, path) == 4
    assert len(pg.records()) == 6
