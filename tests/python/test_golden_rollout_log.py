"""The rollout-log reader (gcvla_ref.rollouts) against the golden format
tests/golden/rollout_log.json, which the server's writer is held to as well
(tests/server/rollout_log_test.cc writes the same records and must give
the lines of rollout_log_records.jsonl and rollout_log_refused.jsonl)."""

import os
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from gcvla_ref.rollouts import list_shards, load_rollouts
from gcvla_testing import golden

FORMAT = golden.load("rollout_log.json")
SHARD = FORMAT["shards_read_in_order"][0]
STEPS = [r for r in FORMAT["records"] if r["kind"] == "step"]
# An episode is (tenant, episode_id): one tenant's records never replace or
# label another's.
OUTCOMES = {(r["tenant"], r["episode_id"]): r["success"]
            for r in FORMAT["records"] if r["kind"] == "outcome"}


def _log(directory, lines):
    """A log directory with one shard holding `lines` (each + '\\n')."""
    os.makedirs(directory, exist_ok=True)
    with open(os.path.join(directory, SHARD), "w", encoding="utf-8") as f:
        f.writelines(line + "\n" for line in lines)
    return directory


def _golden_lines(name):
    with open(golden.path(name), encoding="utf-8") as f:
        return f.read().splitlines()


def test_the_golden_lines_are_one_per_record():
    assert len(_golden_lines("rollout_log_records.jsonl")) == \
        len(FORMAT["records"])
    assert len(_golden_lines("rollout_log_refused.jsonl")) == \
        len(FORMAT["refused"])


def test_the_reader_reads_every_golden_record_back(tmp_path):
    log = str(tmp_path / "log")
    shutil.copy(golden.path("rollout_log_records.jsonl"),
                _log(log, []) + "/" + SHARD)
    r = load_rollouts(log)
    assert len(r) == len(STEPS) and r.skipped_lines == 0
    assert r.episodes == len(OUTCOMES)
    assert r.fingerprints == {s["fingerprint"] for s in STEPS}
    rows = {(t, e, int(s)): i
            for i, (t, e, s) in enumerate(zip(r.tenant, r.episode_id,
                                              r.step))}
    assert len(rows) == len(STEPS)
    for record in STEPS:
        episode = (record["tenant"], record["episode_id"])
        i = rows[episode + (record["step"],)]
        where = f"{episode!r} step {record['step']}"
        for field in ("context", "mu", "latent"):
            assert getattr(r, field).dtype == np.float32
            assert np.array_equal(getattr(r, field)[i],
                                  np.float32(record[field])), (where, field)
        for field in ("sigma", "router_probability", "q_mu", "q_zero"):
            assert getattr(r, field)[i] == np.float32(record[field]), \
                (where, field)
        for field in ("intervened", "router_decision", "mu_selected"):
            assert bool(getattr(r, field)[i]) is record[field], (where, field)
        assert r.gcrf_mode[i] == record["gcrf_mode"], where
        assert r.time_unix_us[i] == record["time_unix_us"], where
        assert bool(r.success[i]) is OUTCOMES[episode], where


def test_another_tenants_records_under_the_same_id_stay_its_own(tmp_path):
    """The golden log holds tenant "other"'s step 0 and outcome under
    "lab"'s episode id "collect-0", written later: lab's step keeps its own
    values and label, and other's step its own."""
    log = str(tmp_path / "log")
    shutil.copy(golden.path("rollout_log_records.jsonl"),
                _log(log, []) + "/" + SHARD)
    r = load_rollouts(log)
    rows = [i for i, (e, s) in enumerate(zip(r.episode_id, r.step))
            if e == "collect-0" and s == 0]
    assert sorted(r.tenant[i] for i in rows) == ["lab", "other"]
    assert r.duplicate_steps == 0
    for i in rows:
        lab = r.tenant[i] == "lab"
        assert bool(r.success[i]) is lab  # lab succeeded, other did not
        assert r.q_mu[i] == np.float32(-0.0123 if lab else 9.5)


def test_a_tenants_own_records_still_replace_each_other(tmp_path):
    """Within one tenant the last record wins, as before: a retried step
    and a relabel."""
    lines = _golden_lines("rollout_log_records.jsonl")
    relabel = lines[len(STEPS)].replace('"success":true', '"success":false')
    relabel = relabel.replace("1750000000000010", "1750000000000099")
    r = load_rollouts(_log(str(tmp_path / "log"), lines + [lines[0],
                                                           relabel]))
    assert r.duplicate_steps == 1
    i = next(i for i, (t, e, s) in enumerate(zip(r.tenant, r.episode_id,
                                                 r.step))
             if (t, e, s) == ("lab", "collect-0", 0))
    assert not r.success[i]


@pytest.mark.parametrize("index", range(len(FORMAT["refused"])))
def test_the_reader_refuses_each_non_finite_value(tmp_path, index):
    line = _golden_lines("rollout_log_refused.jsonl")[index]
    log = _log(str(tmp_path / "log"), [line])
    with pytest.raises(ValueError) as refused:
        load_rollouts(log)
    where = os.path.join(log, SHARD) + ":1"
    assert str(refused.value) == f"{where}: {FORMAT['refused'][index]['error']}"


@pytest.mark.parametrize("kind", ("step", "outcome"))
def test_a_record_without_any_golden_field_is_refused_naming_it(tmp_path,
                                                                 kind):
    record_line = {"step": 0, "outcome": len(STEPS)}[kind]
    line = _golden_lines("rollout_log_records.jsonl")[record_line]
    for field in FORMAT["fields"][kind]:
        if field == "kind":
            continue
        # Drop the field from the golden line as written.
        edited = re.sub(rf',"{field}":(\[[^\]]*\]|"(?:[^"\\]|\\.)*"|[^,}}]*)',
                        "", line, count=1)
        assert edited != line, field
        log = _log(str(tmp_path / f"{kind}-{field}"), [edited])
        with pytest.raises(ValueError,
                           match=f"{kind} record has no field '{field}'"):
            load_rollouts(log)


def test_shards_are_read_in_the_golden_order_and_other_files_ignored(
        tmp_path):
    names = FORMAT["shards_read_in_order"] + FORMAT["files_ignored"]
    for name in sorted(names, reverse=True):  # not in the order wanted
        (tmp_path / name).write_text("")
    assert [os.path.basename(p) for p in list_shards(str(tmp_path))] == \
        FORMAT["shards_read_in_order"]
    # The pattern the writer's names are held to takes the same names.
    pattern = re.compile(FORMAT["shard_name"])
    assert [n for n in names if pattern.match(n)] == \
        FORMAT["shards_read_in_order"]


def test_importing_the_reader_loads_neither_torch_nor_grpc():
    probe = ("import sys, gcvla_ref.rollouts; "
             "print(sorted({'torch', 'grpc'} & set(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True,
                         text=True, timeout=60, check=True).stdout
    assert out.strip() == "[]"
