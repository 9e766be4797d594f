"""A robustness campaign's samples log is the only record of a campaign stopped early: a
later campaign into the same ``--out`` appends to it (each line says which campaign it is
of), never empties it."""

from __future__ import annotations

import json

from cosim.studies import campaign


def test_a_second_campaign_appends_to_the_samples_log(tmp_path, monkeypatch):
    calls = []

    def fake(spec, sample):  # the metrics of one sample, without running it
        calls.append(sample)
        return {"position_error": float(len(calls))}

    monkeypatch.setattr(campaign, "evaluate_sample", fake)
    out = tmp_path / "rob"
    scn = tmp_path / "s.toml"
    scn.write_text('name = "s"\nduration = 0.1\ncontrollers = ["pid"]\n')
    for seed in (1, 2):
        campaign.run_campaign(
            scn, tmp_path, controllers=("pid",), samples=3, seed=seed, out_dir=out
        )
    lines = [json.loads(x) for x in (out / campaign.SAMPLES_LOG).read_text().splitlines()]
    assert len(lines) == 6  # the first campaign's three kept
    assert [(x["seed"], x["sample"]) for x in lines] == [(s, i) for s in (1, 2) for i in range(3)]
    first, second = {x["campaign"] for x in lines[:3]}, {x["campaign"] for x in lines[3:]}
    assert len(first) == len(second) == 1 and first != second
    assert [x["metrics"]["position_error"] for x in lines] == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
