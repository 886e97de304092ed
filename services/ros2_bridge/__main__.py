"""``python -m services.ros2_bridge``"""

from services.common.entry import service_main

from .service import Ros2BridgeSettings, main

raise SystemExit(service_main("ros2_bridge", Ros2BridgeSettings, main))
