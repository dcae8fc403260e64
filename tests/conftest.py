"""Shared fixtures: the motors whose numbers the tests compute by hand."""

from pathlib import Path

import pytest

from dcdiag_daemon.core.profile import ChannelAccuracy, DriveProfile, Limits, MotorParameters

REPO = Path(__file__).resolve().parent.parent
DRIVES = REPO / "drives"

# Isermann, Fault-Diagnosis Systems (2006): the DC motor of his examples.
ISERMANN = MotorParameters(R=1.52, L=6.82e-3, kE=0.33, kM=0.33, J=1.92e-3, kfr=0.36e-3)
# The drive of the paper's Figure 1 (shared/design/method.md).
PAPER = MotorParameters(R=1.2, L=5e-3, kE=0.6, kM=0.6, J=0.01, kfr=0.002)


def make_profile(motor=ISERMANN, step=1e-3, h=(0.01, 0.01, 0.01), omega_min=8.0, gamma=0.05, **kw):
    return DriveProfile(
        name=kw.pop("name", "test-drive"),
        node_id=kw.pop("node_id", 1),
        motor=motor,
        nominal_speed=kw.pop("nominal_speed", 150.0),
        nominal_voltage=kw.pop("nominal_voltage", 60.0),
        step=step,
        accuracy=ChannelAccuracy(*h),
        gamma=gamma,
        omega_min=omega_min,
        limits=kw.pop("limits", Limits(current=8.0, voltage=70.0, speed=200.0)),
        **kw,
    )


@pytest.fixture
def isermann_profile():
    return make_profile()


@pytest.fixture(autouse=True)
def no_virtual_bus_left_open():
    """As python-can's own suite does: a test that leaves a virtual bus open has a bug."""
    from can.interfaces import virtual

    yield
    assert not virtual.channels, f"virtual bus channels left open: {sorted(virtual.channels)}"
