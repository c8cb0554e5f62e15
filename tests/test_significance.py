"""``python -m training.significance``: the paired tests of a comparison's seeds."""
from __future__ import annotations

import json
import math

import pytest
from scipy import stats

from training import significance as sig


@pytest.mark.parametrize("k, n", [(0, 50), (13, 50), (46, 50), (50, 50), (45, 100), (1, 3)])
def test_the_success_interval_is_wilsons_score_interval(k, n):
    """Wilson's closed form at z = Phi^-1(0.975), written out here."""
    z = stats.norm.ppf(0.975)
    centre = (k + z * z / 2) / (n + z * z)
    half = z / (n + z * z) * math.sqrt(k * (n - k) / n + z * z / 4)
    lo, hi = sig.wilson(k, n)
    assert lo == pytest.approx(max(0.0, centre - half), abs=1e-12)
    assert hi == pytest.approx(min(1.0, centre + half), abs=1e-12)
    assert lo <= k / n <= hi


@pytest.mark.parametrize("a, b", [(4, 0), (10, 0), (5, 6), (3, 9), (0, 0)])
def test_mcnemar_is_the_two_sided_binomial_tail_of_the_discordant_seeds(a, b):
    m = a + b
    tail = sum(math.comb(m, i) for i in range(min(a, b) + 1)) / 2 ** m if m else 0.5
    assert sig.mcnemar_exact(a, b) == pytest.approx(min(1.0, 2 * tail), rel=1e-12)


def _entry(policy, successes, times):
    return {"policy": policy, "episodes": [
        {"seed": s, "success": ok, "time_to_sync": t}
        for s, (ok, t) in enumerate(zip(successes, times))]}


def test_pairs_are_by_seed_and_times_only_where_both_solve():
    learned = _entry("learned (x)", [True, True, True, False, True],
                     [1.0, 2.0, 3.0, None, 5.0])
    scripted = _entry("s", [True, False, True, True, True], [2.0, None, 3.0, 4.0, 7.0])
    r = sig.paired(learned, scripted)
    assert (r["learned_successes"], r["scripted_successes"]) == (4, 4)
    assert (r["only_learned"], r["only_scripted"]) == (1, 1)
    assert r["both_solve"] == 3  # seeds 0, 2, 4: differences -1, 0, -2
    assert r["time_difference_median"] == -1.0
    assert r["wilcoxon_p"] == pytest.approx(stats.wilcoxon([-1.0, -2.0], method="approx").pvalue)
    shuffled = dict(scripted, episodes=scripted["episodes"][::-1])  # pairing is by seed
    assert sig.paired(learned, shuffled) == r
    other = _entry("t", [True] * 4, [1.0] * 4)
    with pytest.raises(ValueError, match="ran different seeds"):
        sig.paired(learned, other)


def test_a_time_counts_only_where_both_succeed_seeds_pair_by_name_and_residues_are_ties():
    """A seed one side did not solve stays out of the times even when it has a time to sync (it
    synchronized, then collided); as many seeds but other ones do not pair; a float residue
    (0.1 * 3 against 0.3) is no difference for the signed-rank test."""
    learned = _entry("learned (x)", [True, False], [0.1 * 3, 2.0])
    scripted = _entry("s", [True, True], [0.3, 1.0])
    r = sig.paired(learned, scripted)
    assert r["both_solve"] == 1 and r["time_difference_median"] == pytest.approx(0.0, abs=1e-15)
    assert r["wilcoxon_p"] is None
    shifted = {"policy": "s", "episodes": [dict(e, seed=e["seed"] + 1)
                                           for e in scripted["episodes"]]}
    with pytest.raises(ValueError, match="ran different seeds"):
        sig.paired(learned, shifted)


def test_the_cli_reads_a_compare_folder_and_keeps_an_existing_out(tmp_path, capsys):
    folder = tmp_path / "cmp"
    (folder / "x").mkdir(parents=True)
    results = [_entry("learned (x)", [True] * 10, [1.0] * 10),
               _entry("base", [False] * 2 + [True] * 8, [None] * 2 + [2.0] * 8)]
    (folder / "x" / "results.json").write_text(json.dumps({"policy": "x", "results": results}))
    out = tmp_path / "sig.md"
    assert sig.main([str(folder), "--out", str(out)]) == 0
    text = out.read_text()
    assert "| learned (x) | base | 10/10 " in text and "| 2 / 0 | 0.5 |" in text
    z = 18 / math.sqrt(8 * 9 * 17 / 24 - 8 * (8 * 8 - 1) / 48)  # W = 0, all 8 tied at |d| = 1
    assert f"| 8, -1, {2 * stats.norm.sf(z):.2g} |" in text
    out.write_text("kept")
    assert sig.main([str(folder), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err and out.read_text() == "kept"
    assert sig.main([str(tmp_path / "nothing"), "--out", str(tmp_path / "new" / "deep" / "s.md")]) \
        == 2
    assert "folder" in capsys.readouterr().err and not (tmp_path / "new").exists()


@pytest.mark.parametrize("content, says", [
    ("{not json", "JSONDecodeError"),
    ('{"runs": []}', "KeyError"),
    ('{"results": [{"policy": "learned (x)", "episodes": []}, {"policy": "b", "episodes": []}]}',
     "'learned (x)' ran no episodes")])
def test_a_damaged_results_file_is_named_and_nothing_is_written(content, says, tmp_path, capsys):
    (tmp_path / "cmp" / "x").mkdir(parents=True)
    bad = tmp_path / "cmp" / "x" / "results.json"
    bad.write_text(content)
    out = tmp_path / "sig.md"
    assert sig.main([str(tmp_path / "cmp"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {bad}: not a comparison's results") and says in err, err
    assert err.count("\n") == 1 and not out.exists()
    deep = tmp_path / "new" / "deep" / "sig.md"  # nor are the folders of an --out made
    assert sig.main([str(tmp_path / "cmp"), "--out", str(deep)]) == 2
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize("folder, name", [("compare", "significance.md"),
                                          ("heldout_gap", "significance_heldout_gap.md")])
def test_the_committed_comparisons_give_the_committed_tables(folder, name):
    """docs/results/learned/significance*.md are this command's output on the committed
    comparisons (seeds 0-49; the held-out gap_swap run), not edited by hand."""
    import os

    learned = os.path.dirname(sig.DEFAULT_DIR)
    with open(os.path.join(learned, name)) as f:
        assert f.read() == sig.tables(os.path.join(learned, folder))
