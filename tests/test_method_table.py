"""`robonet compare --by-terrain`: methods against terrains, the layout of the paper's Table I."""

import matplotlib.image
import pytest
from _helpers import finished_codesign_run, finished_training

from robonet import cli
from robonet.cli.method_figure import method_curves
from robonet.cli.method_table import read_study_run


def _study(tmp_path):
    """Two layouts a user may pick: TERRAIN-METHOD/seedS and METHOD/TERRAIN/seedS."""
    for seed, (flat, incline) in enumerate([(300.0, 120.0), (200.0, 100.0)]):
        finished_codesign_run(tmp_path / "flat-robonet" / f"seed{seed}", seed, flat, flat / 30)
        finished_codesign_run(tmp_path / "incline-robonet" / f"seed{seed}", seed, incline, 1.0, terrain="incline")
    for seed, ret in enumerate([250.0, 150.0, 400.0]):    # random search ran a third seed
        finished_codesign_run(tmp_path / "random" / "flat" / f"seed{seed}", seed, ret, ret / 30)
    finished_training(tmp_path / "flat-ant" / "seed0", 0, 350.0)
    return sorted(str(p.parent) for p in tmp_path.glob("**/seed*/*.json"))


def test_methods_are_rows_and_terrains_column_groups(tmp_path, capsys):
    runs = _study(tmp_path)
    summary = tmp_path / "flat-robonet" / "seed1" / "summary.json"   # the longest flat RoboNet run: 31 min
    summary.write_text(summary.read_text().replace('"wall_s": 60.0', '"wall_s": 1860.0'))
    assert cli.main(["compare", *runs, "--by-terrain", "--reference", "robonet", "--markdown"]) == 0
    table, comparisons = capsys.readouterr().out.split("\n\n")[-2:]
    rows = {cells[0]: cells[1:] for cells in _cells(table)}
    # flat: best return, distance, n, timesteps, the longest run's minutes; then incline's five
    assert rows["robonet"] == ["250.0 ± 50.0", "8.33 ± 1.67", "2", "1,000", "31.0", "110.0 ± 10.0", "1.00 ± 0.00",
                               "2", "1,000", "1.0"]
    assert rows["random"][:3] == ["266.7 ± 72.6", "8.89 ± 2.42", "3"] and rows["random"][5:] == ["–", "–", "0", "–", "–"]
    assert rows["ant"][:5] == ["350.0", "7.00", "1", "100,000", "0.5"]
    lines = {tuple(cells[:2]): cells[2:] for cells in _cells(comparisons)}
    assert list(lines) == [("flat", "robonet − ant"), ("flat", "robonet − random")]   # incline: robonet alone
    # 250 - 266.7, pooled s.e. sqrt(50^2 + 72.6^2) = 88.2; robonet won seed 0 (300 > 250) and seed 1 (200 > 150)
    # Welch's t = -0.19 on 3.0 degrees of freedom: p = 0.86
    assert lines["flat", "robonet − random"] == ["best return", "-16.7", "88.2", "-0.2", "0.86", "-0.56", "2 of 2"]
    # one Ant seed: no standard error, so no ratio and no test; seed 0: 300 < 350
    assert lines["flat", "robonet − ant"] == ["best return", "-100.0", "–", "–", "–", "+1.33", "0 of 1"]


def test_design_quality_is_its_own_column_and_what_the_comparisons_compare(tmp_path, capsys):
    """Where every run measured its design's quality (mean over K-trainings that chose nothing), the
    table shows it beside the best return and the comparisons are of it."""
    for seed, (best, quality) in enumerate([(300.0, 280.0), (200.0, 240.0)]):
        finished_codesign_run(tmp_path / "flat-robonet" / f"seed{seed}", seed, best, 10.0, quality=quality)
    for seed, (best, quality) in enumerate([(250.0, 150.0), (150.0, 170.0)]):
        finished_codesign_run(tmp_path / "flat-random" / f"seed{seed}", seed, best, 5.0, quality=quality)
    runs = sorted(str(p.parent) for p in tmp_path.glob("**/seed*/summary.json"))
    assert cli.main(["compare", *runs, "--by-terrain", "--reference", "robonet", "--markdown"]) == 0
    table, comparisons = capsys.readouterr().out.split("\n\n")[-2:]
    rows = {cells[0]: cells[1:] for cells in _cells(table)}
    assert rows["robonet"][:4] == ["250.0 ± 50.0", "10.00 ± 0.00", "260.0 ± 20.0", "5.00 ± 0.00"]
    lines = {tuple(cells[:2]): cells[2:] for cells in _cells(comparisons)}
    # quality 260 ± 20 against 160 ± 10: Δ 100, pooled s.e. 22.4, 4.5 s.e.; both seeds won
    assert lines["flat", "robonet − random"][:4] == ["quality", "+100.0", "22.4", "+4.5"]
    assert lines["flat", "robonet − random"][-1] == "2 of 2"


def _cells(markdown):
    return [[c.strip() for c in line.strip("|").split("|")] for line in markdown.splitlines()[2:]]


def test_a_reference_that_is_no_method_is_one_line(tmp_path, capsys):
    runs = _study(tmp_path)
    assert cli.main(["compare", *runs, "--by-terrain", "--reference", "gfn"]) == 2
    assert capsys.readouterr().err.strip() == \
        "robonet: error: --reference 'gfn' is not a method of these runs; methods: ant, robonet, random"
    assert cli.main(["compare", *runs, "--reference", "robonet"]) == 2
    assert capsys.readouterr().err.strip() == "robonet: error: --reference compares methods, so it needs --by-terrain"


def test_the_figure_pools_each_methods_seeds_per_terrain(tmp_path, capsys):
    runs = _study(tmp_path)
    # RoboNet's flat seeds: seed 1 ran a fourth iteration, which the pooled curve leaves out
    for seed, best in enumerate([(50, 80, 80), (70, 70, 120, 130)]):
        rows = [f"{i},{1000 * i + 100 * seed},{b}" for i, b in enumerate(best, 1)]
        (tmp_path / "flat-robonet" / f"seed{seed}" / "metrics.csv").write_text(
            "iteration,timesteps_spent,best_return_so_far\n" + "\n".join(rows) + "\n")
    curves = method_curves([read_study_run(r) for r in runs])
    robonet = curves["flat", "robonet"]
    assert robonet.seeds == 2 and robonet.timesteps == [1050, 2050, 3050]
    assert robonet.mean == [60, 75, 100] and robonet.se == pytest.approx([10, 5, 20])
    assert curves["flat", "random"].seeds == 3 and curves["incline", "robonet"].seeds == 2
    assert ("flat", "ant") not in curves            # a hand-made design trained alone has no search
    out = tmp_path / "table1.png"
    assert cli.main(["compare", *runs, "--by-terrain", "--plot", str(out)]) == 0
    assert matplotlib.image.imread(out).shape[:2] == (720, 1100)   # a row of two panels per terrain


def test_the_sample_efficiency_panel_pools_the_quality_of_the_best_so_far(tmp_path):
    """Runs that measured their best-so-far design's quality part-way get a third panel: quality against
    timesteps, the final design quality at the candidate timesteps."""
    import json

    from robonet.cli.method_figure import efficiency_curves

    for seed, (q25, q50, final) in enumerate([(100.0, 150.0, 200.0), (120.0, 130.0, 220.0)]):
        path = tmp_path / "flat-robonet" / f"seed{seed}"
        finished_codesign_run(path, seed, 250.0, 8.0, quality=final)
        summary = json.loads((path / "summary.json").read_text())
        summary["candidate_timesteps"] = 4000
        summary["sample_efficiency"] = [
            {"fraction": f, "timesteps": 4000 * f, "quality": {"return_mean": q}} for f, q in ((0.25, q25), (0.5, q50))]
        (path / "summary.json").write_text(json.dumps(summary))
    runs = sorted(str(p.parent) for p in tmp_path.glob("**/seed*/summary.json"))
    curve = efficiency_curves([read_study_run(r) for r in runs])["flat", "robonet"]
    assert curve.seeds == 2 and curve.timesteps == [1000, 2000, 4000]
    assert curve.mean == [110, 140, 210] and curve.se == pytest.approx([10, 10, 10])
    out = tmp_path / "efficiency.png"
    assert cli.main(["compare", *runs, "--by-terrain", "--plot", str(out)]) == 0
    assert matplotlib.image.imread(out).shape[:2] == (360, 1650)   # three panels for the one terrain
