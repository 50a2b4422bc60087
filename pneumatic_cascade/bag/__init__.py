"""MCAP bags for the topic contract, rosbag2 compatible and ROS-free (no rclpy import).

* :mod:`.cdr`      the CDR codec of the contract types: decoders, encoders, packers, node readers,
                   batch (numpy) layouts
* :mod:`.schemas`  ros2msg schema texts as rosbag2 writes them (embedded fallback copies), RIHS01
                   hashes (rosbags)
* :mod:`.qos`      rosbag2 Jazzy ``offered_qos_profiles`` YAML
* :mod:`.writer`   :class:`BagWriter`: raw CDR in, rosbag2 MCAP (file or bag directory) out
* :mod:`.reader`   :func:`open_bag`: streaming, crash-tolerant reader
* :mod:`.repair`   :func:`repair_bag`: a bag cut by a killed writer rewritten complete
                   (``bag repair``)
* :mod:`.bench`    reader/decoder benchmark against mcap, rosbags and mcap_ros2; a synthetic 1 kHz
                   contract bag
"""

from .errors import BagError
from .reader import Bag, FileReport, ReadReport, TopicInfo, open_bag
from .writer import BagWriter

__all__ = ["BagError", "BagWriter", "open_bag", "Bag", "TopicInfo", "ReadReport", "FileReport"]
