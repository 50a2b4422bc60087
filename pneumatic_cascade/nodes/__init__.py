"""ROS 2 node adapters of the pneumatic axis (thin shells around the ROS-free core).

* :mod:`.plant_simulator` -- integrates :class:`~pneumatic_cascade.core.plant.PneumaticAxis` in real
  time, publishes the sensor streams, applies ``valve_command`` with a watchdog.
* :mod:`.cascade_controller` -- the 1 kHz cascade (or PID) controller, a lifecycle node.
* :mod:`.trajectory_generator` -- streams the ``reference`` from the axis' current position.
* :mod:`.valve_driver` -- takes the simulator's place on a real axis (the I/O device).
* :mod:`.bag_recorder` -- records the contract's topics into an MCAP bag.
* :mod:`.axis_container` -- the four nodes of one axis in one process.

The ROS glue they share lives in :mod:`pneumatic_cascade.runtime`: schema-driven parameters
(``params``), diagnostics, loop statistics (``stats``), the steady loop, ``main()``
(``process``).

Topic names, types and QoS come from :mod:`pneumatic_cascade.core.topics`; every parameter is
declared from :func:`pneumatic_cascade.core.config.schema`. Start a node with
``python -m pneumatic_cascade.nodes.<name> --ros-args --params-file config/axis.yaml ...``.
"""
