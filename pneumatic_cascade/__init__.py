"""pneumatic_cascade: variable-structure cascade control of a servo-pneumatic axis.

Where things are:

* ``config``      the configuration schema (one axis: plant, valve, friction, gains, trajectory)
* ``topics``      the ROS topic contract (names, types, QoS, units)
* ``plant``       the simulated axis (paper eqs. 2-6), with ``valve`` (ISO 6358) and ``friction``
(LuGre)
* ``controller``  the cascade law (paper eqs. 12-21) and the PID baseline
* ``trajectory``  references with three analytic derivatives
* ``simulation``  offline closed loop and its metrics
* ``nodes/``      thin ROS 2 adapters (rclpy), one per executable
* ``bag/``        MCAP writing/reading (rosbag2 compatible, ROS-free)
"""

__version__ = "0.1.0"
