"""Input saturation at the plant and the monitor of the input limit (``systems/saturation.py``):
clipping per component and the fraction of cycles over the limit, against hand-computed values."""

import numpy as np
import pytest

from lqgobs_drake.errors import LQGObsError


# -- plant saturation and the monitor ------------------------------------------------------------
def test_saturation_clips_and_monitor_counts_cycles():
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from lqgobs_drake.systems.saturation import (
        InputLimitMonitor,
        add_input_saturation,
        input_limit_metrics,
    )

    builder = DiagramBuilder()
    src = builder.AddSystem(ConstantVectorSource(np.array([3.0, -0.5, -7.0])))
    sat = add_input_saturation(builder, u_max=[2.0, 2.0, 5.0], size=3, name="sat")
    mon = builder.AddSystem(InputLimitMonitor(2.0, size=3, period=0.1))
    builder.Connect(src.get_output_port(0), sat.GetInputPort("u"))
    builder.Connect(src.get_output_port(0), mon.GetInputPort("u"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(0.95)  # updates at 0, 0.1, …, 0.9: 10 cycles
    ctx = sim.get_context()
    np.testing.assert_array_equal(
        sat.GetOutputPort("u").Eval(sat.GetMyContextFromRoot(ctx)), [2.0, -0.5, -5.0]
    )
    got = mon.metrics(mon.GetMyContextFromRoot(ctx))
    assert got == {"max_input": 7.0, "input_over_limit_fraction": 1.0}
    log = np.array([[0.5, 0.1], [2.5, 0.0], [0.0, -1.9], [-3.0, 0.0]])
    assert input_limit_metrics(log, 2.0) == {"max_input": 3.0, "input_over_limit_fraction": 0.5}
    with pytest.raises(LQGObsError, match="input_limit"):
        add_input_saturation(builder, u_max=-1.0, size=3)
