"""The first-fit measurement: fresh processes, the cache off, filled, then loaded."""

import pytest

from experiments import first_fit


def test_refuses_an_unknown_case():
    with pytest.raises(ValueError, match="cases must be among"):
        first_fit.run(["readme", "gridworld"], progress=None)


@pytest.mark.slow
def test_a_later_process_loads_the_readme_fit_and_draws_the_same(tmp_path):
    rows = first_fit.run(["readme"], progress=None)
    by_mode = {row["cache"]: row for row in rows}
    assert set(by_mode) == set(first_fit.MODES)
    assert by_mode["off"]["programs_from_cache"] == 0
    assert by_mode["later"]["programs_from_cache"] >= 1
    # a loaded program runs the same computation: the same draws to the last bit
    assert len({row["draws_sum"] for row in rows}) == 1
    paths = first_fit.write(rows, tmp_path)
    assert [p.name for p in paths] == ["first_fit.csv", "first_fit.md"]
    assert "fit_s" in paths[0].read_text().splitlines()[0]
