"""ROS 2 node adapters of the pneumatic axis (thin shells around the ROS-free core).

* :mod:`.plant_simulator` -- integrates :class:`~pneumatic_cascade.core.plant.PneumaticAxis` in real
  time, publishes the sensor streams, applies ``valve_command`` with a watchdog.
* :mod:`.cascade_controller` -- the 1 kHz cascade (or PID) controller, a lifecycle node.
* :mod:`.trajectory_generator` -- streams the ``reference`` from the axis' current position.
* :mod:`.common` -- schema-driven parameters, diagnostics, loop statistics, ``main()`` boilerplate.

Topic names, types and QoS come from :mod:`pneumatic_cascade.core.topics`; every parameter is
declared
from :func:`pneumatic_cascade.core.config.schema`. Start a node with
``python -m pneumatic_cascade.nodes.<name> --ros-args --params-file config/axis.yaml ...``.
"""
