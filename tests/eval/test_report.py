"""The reproduction report (issue 15): verdict rules on constructed numbers, the transcribed paper
values against the papers' own arithmetic, the table declarations, and a 2-table smoke report end to
end (Markdown and HTML hold the same tables; a second call does no work; a lost done-marker reruns
exactly that job)."""

from __future__ import annotations

import html.parser
import json
import math
from dataclasses import replace
from pathlib import Path

import pytest
from parceldata.eval import report_tables as rt
from parceldata.eval import verdict as vd

# ----------------------------------------------------------------------------- verdicts -----


def test_reproduced_when_the_effect_exceeds_the_std():
    v = vd.judge([2.0, 2.2, 1.8], +1)
    assert v.label == vd.REPRODUCED
    assert v.effect == pytest.approx(2.0)
    assert v.std == pytest.approx(0.2)  # sample std of 2.0, 2.2, 1.8
    assert v.n == 3
    assert v.standardized == pytest.approx(10.0)


def test_not_reproduced_when_the_opposite_direction_exceeds_the_std():
    v = vd.judge([2.0, 2.2, 1.8], -1)  # the paper wants a < b
    assert v.label == vd.NOT_REPRODUCED
    assert v.standardized == pytest.approx(-10.0)


def test_inconclusive_within_the_std():
    v = vd.judge([0.5, -0.3, 0.1], +1)  # mean 0.1, std 0.4
    assert v.effect == pytest.approx(0.1)
    assert v.std == pytest.approx(0.4)
    assert v.label == vd.INCONCLUSIVE


def test_the_std_rule_is_strict_and_uses_the_sample_std():
    # [1, 2, 3, 4]: mean 2.5, sample std sqrt(5/3) = 1.29099 (ddof = 1; the population std would be 1.118)
    v = vd.judge([1.0, 2.0, 3.0, 4.0], +1)
    assert v.std == pytest.approx(math.sqrt(5 / 3))
    assert v.label == vd.REPRODUCED
    # mean 1, sample std sqrt(2) = 1.414 > 1: the same sign, yet inconclusive
    assert vd.judge([0.0, 2.0], +1).label == vd.INCONCLUSIVE
    assert vd.judge([0.0, 2.0], -1).label == vd.INCONCLUSIVE
    # [0, 1, 2]: mean 1 and sample std 1 exactly; "exceeds" is strict, so the tie is inconclusive
    v = vd.judge([0.0, 1.0, 2.0], +1)
    assert (v.effect, v.std) == (1.0, 1.0) and v.label == vd.INCONCLUSIVE
    assert vd.judge([0.01, 1.01, 2.01], +1).label == vd.REPRODUCED  # mean 1.01 > std 1
    assert vd.judge([-0.01, -1.01, -2.01], +1).label == vd.NOT_REPRODUCED


def test_one_seed_is_inconclusive_unless_deterministic():
    assert vd.judge([5.0], +1).label == vd.INCONCLUSIVE
    assert vd.judge([5.0], +1).std is None
    assert vd.judge([5.0], +1, deterministic=True).label == vd.REPRODUCED
    assert vd.judge([-5.0], +1, deterministic=True).label == vd.NOT_REPRODUCED
    assert vd.judge([0.0], +1, deterministic=True).label == vd.INCONCLUSIVE  # no difference at all


def test_smoke_is_not_meaningful_and_floors_withhold_the_verdict():
    v = vd.judge([2.0, 2.2, 1.8], +1, smoke=True)
    assert v.label == vd.NOT_MEANINGFUL and v.effect == pytest.approx(2.0)  # the effect is still given
    v = vd.judge([2.0, 2.2, 1.8], +1, missed_floors=["yolov3_slim missed its floor AP50 >= 0.3 (got 0.120)"])
    assert v.label == vd.NO_VERDICT and "missed its floor" in v.reason
    assert vd.judge([], +1).label == vd.NO_VERDICT


def test_floor_checks():
    f = vd.Floor("AP50", 0.3)
    assert vd.check_floor(f, [0.31, 0.35]).met
    assert not vd.check_floor(f, [0.25, 0.33]).met  # mean 0.29
    assert vd.check_floor(f, [0.25, 0.33]).mean == pytest.approx(0.29)
    assert not vd.check_floor(f, [0.5, None]).met  # a seed without a value misses it
    assert not vd.check_floor(f, []).met
    low = vd.Floor("NME", 0.15, higher_is_better=False)
    assert low.met(0.1) and not low.met(0.2) and low.describe() == "NME <= 0.15"


def test_paper_sign():
    assert vd.paper_sign(98.28, 91.75) == 1
    assert vd.paper_sign(12.68, 13.76) == -1
    assert vd.paper_sign(None, 3.0) is None
    assert vd.paper_sign(None, None, declared=1) == 1
    assert vd.paper_sign(1.0, 1.0) is None
    with pytest.raises(ValueError):
        vd.paper_sign(1.0, 2.0, declared=2)


# ------------------------------------------------------------------------- paper values -----

def _v(seed: str, table: str, row: str, col: str) -> float:
    c = rt.paper_tables()[(seed, table)].cell(row, col)
    assert c is not None and c.value is not None, (seed, table, row, col)
    return c.value


def test_paper_deltas_agree_with_the_transcribed_values():
    """Where a paper prints "value (+delta)", the delta is the difference to its baseline row."""
    base_rows = {("001", "Table 2"): "YOLOv5s (Baseline)", ("001", "Table 3"): "YOLOv5s + Self-Attention",
                 ("001", "Table 4"): "MS-ST (Baseline)", ("002", "Detector comparison"): "Imp-YOLOv3"}
    checked = 0
    for key, base in base_rows.items():
        t = rt.paper_tables()[key]
        assert t.deltas
        for row, d in t.deltas.items():
            for col, delta in d.items():
                assert t.rows[row][col].value - t.rows[base][col].value == pytest.approx(delta, abs=0.006), (key, row,
                                                                                                            col)
                checked += 1
    assert checked == 2 * 3 + 2 + 3 * 3 + 2


def test_paper_reductions_and_cross_references():
    # seed 000 Table 3: the reductions are 1 - value / baseline (the paper rounds; 20 % params is off by 0.2)
    for r in (10, 20, 40, 60, 80):
        row = f"YOLOv3 ({r}%Pruned)"
        p = 100 * (1 - _v("000", "Table 3", row, "Parameter Amount (MB)") / _v("000", "Table 3", "YOLOv3 (Baseline)",
                                                                             "Parameter Amount (MB)"))
        assert p == pytest.approx(_v("000", "Table 3", row, "Parameter Reduction (%)"), abs=0.25)
        t = 100 * (1 - _v("000", "Table 3", row, "Inference Time (s)") / 0.0161)
        assert t == pytest.approx(_v("000", "Table 3", row, "Time Reduction (%)"), abs=0.1)
    # the same network in two tables
    assert _v("000", "Table 6", "Ours", "Detection Accuracy (%)") == _v("000", "Table 5", "end-to-end + multi-task",
                                                                         "Detection Accuracy (%)")
    assert _v("000", "Table 6", "Ours", "Inference Time (s)") == pytest.approx(
        _v("000", "Table 5", "end-to-end + multi-task", "Inference Time in GPU (s)"), abs=1e-4)
    assert _v("000", "Table 4", "λd (λs = 0.001, λf = 0.0005) / 40%", "MAP (%)") == _v(
        "000", "Table 3", "YOLOv3 (40%Pruned)", "MAP(%)")
    assert _v("004", "Table 3", "ParcelNet(D169)", "Parameter amount") == _v("004", "Table 1", "ParcelNet(D169)",
                                                                             "Parameter amount")
    assert _v("004", "Table 4", "ParcelNet(D169)", "Top1 (%)") == _v("004", "Table 2", "ParcelNet(D169)", "Top1 (%)")
    # seed 001 §3.4: 94.3 % is "a 4.6 % improvement" over [20]'s (VSMT's) 89.7 %, seed 000's robot rate
    assert _v("001", "Table 6", "VS-MF (k_OD = 2, k_NV = 1, k_H = 1)", "Sorting Success Rate") - _v(
        "000", "Robot sorting", "Ours (UR-5, suction cup, Kinect V2)", "Sorting success rate (%)") == pytest.approx(4.6)
    # seed 001 §3.2: "an improvement of 27.94 %" of E2E multi-task over cascaded single-task on the CPU
    assert 100 * (1 - 0.2764 / _v("000", "Table 5", "cascaded + single-task", "Inference Time in CPU (s)")) == \
        pytest.approx(27.94, abs=0.02)


def test_seed_003_table_4_1_matches_its_text():
    t = rt.paper_tables()[("003", "Table 4.1")]
    objects = [r for r in t.rows if r != rt.MEAN_ROW]
    assert len(objects) == 13
    # §4.9: the 45° accuracy fell "to a minimum of 0.69 mAP ... the remote control"
    pose = "45° pose (450 lm) (%)"
    assert min(t.rows[r][pose].value for r in objects) == 69 and t.rows["Remote control"][pose].value == 69
    # §4.8: "above 75 %" under occlusion; §4.7: "above 0.90 mAP under both" lighting conditions
    assert min(t.rows[r]["50% occlusion (450 lm) (%)"].value for r in objects) == 75
    assert min(t.rows[r]["450 lm bulb (%)"].value for r in objects) >= 90
    assert t.rows[rt.MEAN_ROW]["450 lm bulb (%)"].value == pytest.approx(1196 / 13)
    assert t.rows["Onion"]["Successful grasps (450 lm)"].value == 1.0
    t51 = rt.paper_tables()[("001", "Table 5")].cell("MS-ST", "MAE of Pose")
    assert (t51.value, t51.std) == (0.23, 0.02)


# --------------------------------------------------------------------- table declarations -----

def test_every_declaration_points_at_real_rows_columns_and_paper_cells():
    from parceldata.models.registry import get_model, list_models

    papers = rt.paper_tables()
    assert len(set(rt.TABLE_IDS)) == len(rt.TABLE_IDS)
    pending = {"vsmt_kpnet", "msst", "parcelnet", "gqcnn_suction"}  # on other branches when this was written
    for t in rt.TABLES:
        pt = papers[(t.seed, t.paper_table)]
        ids = [r.id for r in t.rows]
        assert len(set(ids)) == len(ids), t.id
        for c in t.cols:
            assert c.paper is None or c.paper in pt.header, (t.id, c.paper)
            assert c.relative_to is None or c.relative_to in ids
        for r in t.rows:
            if isinstance(r.paper, tuple):
                assert pt.cell(*r.paper) is not None, (t.id, r.paper)
            elif r.paper is not None:
                assert r.paper in pt.rows, (t.id, r.paper)
            if r.train is not None:
                assert r.train.model in list_models() or r.train.model in pending, r.train.model
                if r.train.model in list_models():
                    entry = get_model(r.train.model)
                    fields = set(entry.config_class.__dataclass_fields__)
                    assert set(r.train.config) <= fields, (t.id, r.id)
            assert r.eval_on == "base" or r.eval_on in rt.CONDITIONS
        for cl in t.claims:
            t.row(cl.a), t.row(cl.b), t.col(cl.col)
    # the coverage
    have = {(t.seed, t.paper_table) for t in rt.TABLES}
    for key in [("000", f"Table {i}") for i in (3, 4, 5, 6)] + [("000", "Robot sorting")] + \
            [("001", f"Table {i}") for i in (2, 3, 4, 5, 6)] + [("002", "Detector comparison"), ("002", "GQ-CNN"),
                                                                 ("003", "Table 4.1"), ("003", "Table 4.2")] + \
            [("004", f"Table {i}") for i in (1, 2, 3, 4)]:
        assert key in have, key


def test_missing_models_and_unknown_config_fields_are_reported_not_raised():
    from parceldata.eval.report import NOT_REBUILT, OK, Planner
    from parceldata.eval.report_jobs import Context

    p = Planner("smoke", 1, Context())
    spec = rt.get_table("003-T4.2")
    rp = p.row(spec, replace(spec.rows[0], train=rt.Train("no_such_model")))
    assert (rp.status, rp.reason) == (NOT_REBUILT, "model no_such_model not available")
    rp = p.row(spec, replace(spec.rows[0], train=rt.Train("ssd_r50", config={"no_such_field": 1})))
    assert rp.status == NOT_REBUILT and "no_such_field" in rp.reason and "report_tables.py" in rp.reason
    rp = p.row(spec, spec.rows[0])
    assert rp.status == OK and [sorted(s) for s in rp.jobs] == [["latency"]]
    quick = Planner("quick", 1, Context())
    rp = quick.row(rt.get_table("001-T2"), rt.get_table("001-T2").row("mmi"))
    assert rp.status == "left out" and not rp.jobs


def test_pipeline_pick_rows_depend_on_their_seeds_runs_and_carry_the_conditions():
    """000-SR's system row is the pick test's model policy on the same seed's 40 %-pruned yolov3_slim and
    E2E multi-task vsmt_kpnet; 003-T4.1's grasps row is ssd_r50 with the box centre in 450 lm scenes."""
    from parceldata.eval.report import Planner
    from parceldata.eval.report_jobs import Context

    p = Planner("smoke", 2, Context())
    rp = p.row(rt.get_table("000-SR"), rt.get_table("000-SR").row("system"))
    for seed, src in enumerate(rp.jobs):
        pick = src["pick"]
        assert pick.key["policy"] == "model" and pick.key["order"] == "vsmt" and set(pick.deps) == {"detector", "grasp"}
        det, grasp = pick.deps["detector"], pick.deps["grasp"]
        assert det.key["finetune"] and det.key["seed"] == seed and det.deps["pruned"].key == {"ratio": 0.4}
        assert grasp.key["model"] == "vsmt_kpnet" and grasp.key["config"] == {"structure": "e2e_multi"}
        assert grasp.key["seed"] == seed
        # rendered like the base dataset the pipeline's networks trained on
        assert pick.key["overrides"]["image"] == {"width": 96, "height": 72}
    assert rp.jobs[0]["pick"].hash != rp.jobs[1]["pick"].hash
    # The same trainings as Table 3's 40 % row and Table 5's E2E multi-task row (one cached job each).
    t3 = p.row(rt.get_table("000-T3"), rt.get_table("000-T3").row("p40"))
    assert t3.jobs[0]["eval"].deps["run"] is rp.jobs[0]["pick"].deps["detector"]
    rp = p.row(rt.get_table("003-T4.1"), rt.get_table("003-T4.1").row("grasps"))
    pick = rp.jobs[0]["pick"]
    assert set(pick.deps) == {"detector"} and pick.deps["detector"].key["model"] == "ssd_r50"
    assert pick.key["overrides"]["lighting"] == {"level": "dim", "lumens": [450.0, 450.0]}
    assert pick.key["overrides"]["image"] == {"width": 96, "height": 72}
    # a pipeline of a model that is not registered is reported, like a trained row's
    row = rt.get_table("000-SR").row("system")
    bad = replace(row, pick=replace(row.pick, pipeline=(rt.Train("no_such_detector"), None)))
    assert p.row(rt.get_table("000-SR"), bad).reason == "model no_such_detector not available"


def test_suction_trainings_share_one_candidates_job():
    """gqcnn_suction trains on the gripper-labelled candidates of the dataset (as `parceldata train`
    labels them first): one candidates job per dataset and model config, a dependency of every seed."""
    from parceldata.eval.report import Planner
    from parceldata.eval.report_jobs import Context

    p = Planner("smoke", 2, Context())
    rp = p.row(rt.get_table("002-GQ"), rt.get_table("002-GQ").row("gq"))
    trains = [src["train"] for src in rp.jobs]
    cands = [t.deps["candidates"] for t in trains]
    assert cands[0] is cands[1] and cands[0].kind == "candidates" and cands[0].deps["data"] is trains[0].deps["data"]
    assert "candidates" not in p.train(rt.Train("yolov3_slim"), 0).deps


# --------------------------------------------------------------------------- end to end ------

class _Tables(html.parser.HTMLParser):
    """The cell texts of every <table> of an HTML page."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[list[list[str]]] = []
        self.cell: list[str] | None = None
        self.imgs: list[str] = []

    def handle_starttag(self, tag, attrs):
        if tag == "table":
            self.tables.append([])
        elif tag == "tr":
            self.tables[-1].append([])
        elif tag in ("td", "th"):
            self.cell = []
        elif tag == "img":
            self.imgs.append(dict(attrs)["src"])

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self.cell is not None:
            self.tables[-1][-1].append("".join(self.cell).strip())
            self.cell = None

    def handle_data(self, data):
        if self.cell is not None:
            self.cell.append(data)


def _md_tables(text: str) -> list[list[list[str]]]:
    out, cur = [], None
    for line in text.splitlines():
        if line.startswith("|"):
            cells = [c.strip().replace("\\|", "|").replace("`", "").replace("**", "")
                     for c in line.strip().strip("|").split(" | ")]
            if all(set(c) <= {"-"} and c for c in cells):
                continue  # the separator row
            if cur is None:
                cur = []
                out.append(cur)
            cur.append(cells)
        else:
            cur = None
    return out


def _statuses(out: Path) -> dict[str, str]:
    return {j["job"]: j["status"] for j in json.loads((out / "jobs.json").read_text())["jobs"]}


def test_smoke_report_of_two_tables_end_to_end(tmp_path):
    from parceldata.eval.report import build_report

    out = tmp_path / "rep"
    res = build_report("smoke", out, tables=",".join(rt.DEMO_TABLES), seeds=1, workers=1, threads=1,
                       progress=False, log=lambda m: None)
    md = res.markdown.read_text()
    page = res.html.read_text()
    # every verdict of the smoke profile is "not meaningful"; the tables were rebuilt
    assert res.claims and {c.label for c in res.claims} == {vd.NOT_MEANINGFUL}
    assert [t.status for t in res.tables] == ["ok", "ok"]
    # seed 003's grasps: the pick test of the SSD run with the box centre (smoke: its few picks, or none)
    grasps = next(line for line in md.splitlines() if line.startswith("| successful grasps (450 lm) |"))
    assert "0.64" in grasps and ("n/a: sorting_success_pick not produced" in grasps or "%" not in grasps)
    # the HTML holds every table of the Markdown, cell for cell, and inlines every figure
    parser = _Tables()
    parser.feed(page)
    md_tables = _md_tables(md)
    assert len(md_tables) >= 6 and parser.tables == md_tables
    figs = sorted(p.name for p in (out / "figures").iterdir())
    assert {"003-T4_1_pr.png", "003-T4_1_loss.png", "003-T4_1_bars_ap.png", "003-T4_2_curve_fps.png"} <= set(figs)
    assert len(parser.imgs) == len(figs) and all(s.startswith("data:image/png;base64,") for s in parser.imgs)
    assert md.count("](figures/") == len(figs)
    # paper values beside ours
    assert "| 1600 lm | 98.15 |" in md and "| 500 x 500 | 25 |" in md
    first = _statuses(out)
    assert set(first.values()) == {"ran"} and len(first) == 15

    # a second call does no work: every job is a cache hit, none ran (jobs.log of both calls)
    res2 = build_report("smoke", out, tables=",".join(rt.DEMO_TABLES), seeds=1, workers=1, threads=1,
                        progress=False, log=lambda m: None)
    assert set(_statuses(out).values()) == {"cached"}
    log = [json.loads(x) for x in (out / "cache" / "jobs.log").read_text().splitlines()]
    assert sum(x["status"] == "ran" for x in log) == 15 and sum(x["status"] == "cached" for x in log) == 15
    assert res2.markdown.read_text().split("## Profile settings")[1].split("## Jobs")[0] == \
        md.split("## Profile settings")[1].split("## Jobs")[0]  # the same tables from the cache

    # an interrupted job resumes: without its done-marker only that job runs again (the training's
    # last.pt is kept, so it resumes after its last epoch; the evaluations that depend on it stay cached)
    train = next(j["job"] for j in json.loads((out / "jobs.json").read_text())["jobs"] if j["kind"] == "train")
    run = out / "cache" / "train" / train
    (run / "done.json").unlink()
    assert (run / "run" / "last.pt").is_file()
    build_report("smoke", out, tables=",".join(rt.DEMO_TABLES), seeds=1, workers=1, threads=1, progress=False,
                 log=lambda m: None)
    st = _statuses(out)
    assert st[train] == "ran" and sum(v == "ran" for v in st.values()) == 1
    assert (run / "done.json").is_file()


def _fake_outcomes(planner, metrics_by_model_seed):
    """Finished-job outcomes for every planned job, with eval metrics from a constructed table."""
    from parceldata.eval.report_jobs import Outcome

    out = {}
    for j in planner.graph.ordered():
        summary = {}
        if j.kind == "eval":
            run = j.deps["run"]
            model = run.key["model"] + ("+plain" if run.key["config"].get("sparsity") == "none" else "")
            summary = {"metrics": metrics_by_model_seed[model][run.key["seed"]], "skipped": {}, "pr": None}
        out[j.hash] = Outcome("cached", summary, dir="")
    return out


def test_claims_from_constructed_runs_follow_the_rules_and_the_floors():
    """002-DET in the quick profile with 2 seeds, every job's result constructed: the collector scales
    the values (x100), pairs them per seed, follows the paper's declared direction and withholds the
    verdict of a model below its floor."""
    from parceldata.eval.report import Collector, Planner
    from parceldata.eval.report_jobs import Context

    spec = rt.get_table("002-DET")
    p = Planner("quick", 2, Context())
    plans = {r.id: p.row(spec, r) for r in spec.rows}
    imp = [{"AP50": 0.50, "F1": 0.60, "precision": 0.70, "ROC_AUC": 0.80},
           {"AP50": 0.52, "F1": 0.62, "precision": 0.72, "ROC_AUC": 0.81}]
    yolo = [{"AP50": 0.40, "F1": 0.50, "precision": 0.80, "ROC_AUC": 0.81},
            {"AP50": 0.41, "F1": 0.53, "precision": 0.83, "ROC_AUC": 0.79}]
    res = Collector(p, _fake_outcomes(p, {"imp_yolov3": imp, "yolov3_slim+plain": yolo})).table(spec, plans, "f")
    by = {c.col: c for c in res.claims}
    assert by["f1"].label == vd.REPRODUCED  # +10, +9 points: mean 9.5 > std 0.71
    assert by["f1"].verdict.effect == pytest.approx(9.5) and by["f1"].verdict.std == pytest.approx(math.sqrt(0.5))
    assert by["acc"].label == vd.NOT_REPRODUCED  # -10, -11 points against the paper's "more accurate"
    assert by["auc"].label == vd.INCONCLUSIVE  # -0.01, +0.02: within the std
    assert res.cells[("imp", "f1")].values == [pytest.approx(60.0), pytest.approx(62.0)]
    assert {c.label for c in res.claims if c.a == "rcnn" or c.b == "rcnn"} <= {"not rebuilt"}

    low = [{**m, "AP50": 0.25} for m in yolo]  # YOLOv3 below its floor AP50 >= 0.3
    res = Collector(p, _fake_outcomes(p, {"imp_yolov3": imp, "yolov3_slim+plain": low})).table(spec, plans, "f")
    assert {c.label for c in res.claims} == {vd.NO_VERDICT}
    assert all("missed its floor AP50 >= 0.3 (got 0.250)" in c.reason for c in res.claims)

    smoke = Planner("smoke", 2, Context())
    plans = {r.id: smoke.row(spec, r) for r in spec.rows}
    res = Collector(smoke, _fake_outcomes(smoke, {"imp_yolov3": imp, "yolov3_slim+plain": low})).table(spec, plans,
                                                                                                     "f")
    assert {c.label for c in res.claims} == {vd.NOT_MEANINGFUL}  # smoke: no floor, no verdict


def _children() -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            out.setdefault(ppid, []).append(int(d.name))
    return out


def _alive(pid: int) -> bool:
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc (Linux)")
@pytest.mark.parametrize("how", ["SIGKILL", "SIGTERM"])
def test_a_killed_report_leaves_no_worker_running(tmp_path, how):
    """`kill` or `kill -9` of a report with --workers 2 stops its pool workers too: none goes on writing
    into the cache that the next call resumes (each worker watches the report's process). The idle fork
    server and resource tracker (the report's children) are not workers; the workers are their children."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "rep"
    proc = subprocess.Popen([sys.executable, "-m", "parceldata", "report", "--profile", "smoke", "--out", str(out),
                             "--tables", "000-T5", "--seeds", "2", "--workers", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while not list((out / "cache").glob("train/*/log.txt")) and time.time() < deadline:
            time.sleep(0.2)  # a training job has started in a worker
        assert proc.poll() is None, "the report finished before it could be killed"
        tree = _children()
        workers = [w for c in tree.get(proc.pid, []) for w in tree.get(c, [])]
        assert len(workers) >= 2
        proc.send_signal(getattr(signal, how))
        proc.wait(timeout=60)
        deadline = time.time() + 20
        while any(_alive(w) for w in workers) and time.time() < deadline:
            time.sleep(0.2)
        assert not [w for w in workers if _alive(w)]
    finally:
        if proc.poll() is None:
            proc.kill()
