"""Reference signals: the paper's formulas and analytic derivatives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehss_fmu.signals import SIGNALS, make_reference

PAPER = {
    "arctan_sine": lambda t: 0.06 * math.atan(math.sin(20 * math.pi * t)) * (1 - math.exp(-8 * t)),
    "sine": lambda t: 0.06 * math.sin(2 * math.pi * t),
    "multisine": lambda t: 0.05 * math.sin(2 * math.pi * t) + 0.03 * math.sin(4 * math.pi * t),
    "quasi_sine": lambda t: 0.025 - 0.025 * math.cos(4 * math.pi * t) * (1 - math.exp(-t)),
}


@pytest.mark.parametrize("name", list(SIGNALS))
def test_defaults_are_the_paper_signals(name: str) -> None:
    ref = make_reference(name)
    for t in np.linspace(0, 3, 301):
        assert ref(t)[0] == pytest.approx(PAPER[name](t), abs=1e-15)


@pytest.mark.parametrize("name", list(SIGNALS))
def test_derivatives_match_central_differences(name: str) -> None:
    ref = make_reference(name)
    d = 1e-6
    for t in np.linspace(0.013, 2.0, 97):
        jet, up, down = ref(t), ref(t + d), ref(t - d)
        for order in (1, 2, 3):
            fd = (up[order - 1] - down[order - 1]) / (2 * d)
            scale = max(1.0, abs(jet[order]))
            assert abs(jet[order] - fd) <= 1e-5 * scale, (name, t, order, jet[order], fd)


def test_unknown_reference_and_parameter_are_named() -> None:
    with pytest.raises(ValueError, match="'square'"):
        make_reference("square")
    with pytest.raises(ValueError, match="'amp'"):
        make_reference("sine", amp=1.0)
    with pytest.raises(ValueError, match=r"sine\.frequency"):
        make_reference("sine", frequency=-1.0)


@pytest.mark.parametrize("name", list(SIGNALS))
def test_jets_of_many_times_equal_the_jet_of_each(name: str) -> None:
    """The one formula, evaluated with numpy on an array (what the in-process loop and the
    controller FMU's blocks use) and with math per time (a reference called alone, the
    FMU's jet at t_0 and off the grid): equal to the last bits (the two libraries'
    elementary functions may differ by an ulp; on the project VM they are bit-identical)."""
    ref = make_reference(name)
    times = np.arange(5001) * 1e-3 + 0.0005 * (name == "sine")
    many = ref.jets(times)
    for order in range(4):
        each = np.array([ref(float(t))[order] for t in times])
        scale = np.max(np.abs(each))
        assert many[order].shape == times.shape
        assert np.max(np.abs(many[order] - each)) <= 4e-16 * scale, (name, order)


def test_loop_gives_a_plain_callable_reference_the_same_run() -> None:
    """The loop's jets of a whole run (a built-in signal) and a reference called at each
    sample (any callable) drive the same run."""
    from ehss_fmu.loop import simulate

    ref = make_reference("arctan_sine")
    table = simulate("ndo_anc", ref, 0.3)
    called = simulate("ndo_anc", lambda t: ref(t), 0.3)
    for name in ("y", "v", "p_L", "u", "y_d"):
        a, b = getattr(table, name), getattr(called, name)
        assert np.max(np.abs(a - b)) <= 1e-12 * np.max(np.abs(b)), name
