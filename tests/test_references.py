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
