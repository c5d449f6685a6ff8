"""The study tables say what their metrics mean (issue 12, newcomer friction)."""

from __future__ import annotations

from dobsym.examples import glucose_study as glucose
from dobsym.examples import maglev_study as maglev


def test_maglev_legend_explains_the_columns():
    text = maglev._legend()
    # the run length behind RMS and cost, the observer labels, what "lost levitation" means
    assert "slope 5 s" in text and "sine 20 s" in text
    assert "cost (2.9)" in text and "gamma = 0.1" in text
    for label in ('"decoupled"', '"thesis"', '"full"'):
        assert label in text
    assert '"lost levitation"' in text and "[1, 50] mm" in text


def test_glucose_legend_states_the_conventions():
    text = glucose._legend()
    assert "basal included" in text  # whether the insulin total includes the basal
    assert "C_H in grams of CHO" in text  # the meal-unit convention used
    assert "50 g at 8 h" in text and "every 5 min" in text
