"""The rig's std_srvs services (the plant's ``/clutch_plant/reset``, std_srvs/Trigger) as
Foxglove services: advertised with their ROS 2 definitions (``ros2msg``), called with CDR.

A call from a client is deserialized, sent to the ROS service exactly as ``ros2 service
call`` sends it, and the node's response goes back serialized; a service that does not
answer in time, or is gone, fails the call with a message the client shows.
"""

from __future__ import annotations

import importlib
import sys
import time as wall
from pathlib import Path
from typing import Any

CALLABLE_TYPES = ("std_srvs/srv/Trigger", "std_srvs/srv/Empty", "std_srvs/srv/SetBool")
CALL_TIMEOUT = 5.0  # s a client's call waits for the node's answer


def service_class(srvtype: str):
    """The rclpy service class of ``pkg/srv/Name``."""
    package, _, name = srvtype.rpartition("/")
    return getattr(importlib.import_module(package.replace("/", ".")), name)


def _share_dirs(package: str) -> list[Path]:
    """Where ``package``'s share directory may be: the ament index (a ROS install), then
    this Python's prefix (the PyPI wheels of this environment)."""
    found = []
    try:
        from ament_index_python.packages import get_package_share_directory

        found.append(Path(get_package_share_directory(package)))
    except (ImportError, LookupError, ValueError, OSError):  # no ament index here
        pass
    return [*found, Path(sys.prefix) / "share" / package]


def definition(srvtype: str) -> tuple[str, str]:
    """(request, response) definitions of ``pkg/srv/Name`` from its installed .srv file
    (comments dropped); OSError when it is nowhere."""
    package, _, name = srvtype.partition("/srv/")
    for share in _share_dirs(package):
        path = share / "srv" / f"{name}.srv"
        if path.is_file():
            break
    else:
        raise OSError(f"no {name}.srv in {', '.join(map(str, _share_dirs(package)))}")
    lines = [line.split("#", 1)[0].rstrip() for line in path.read_text().splitlines()]
    body = "\n".join(line for line in lines if line.strip())
    request, _, response = body.partition("---")
    return request.strip(), response.strip()


def wait_for(future, timeout: float) -> Any:
    """A service's response, waited for ``timeout`` s on this (an SDK) thread while the
    node's executor completes it; None when it did not come."""
    deadline = wall.monotonic() + timeout
    while not future.done() and wall.monotonic() < deadline:
        wall.sleep(0.001)
    return future.result() if future.done() else None


class ServiceBridge:
    """Foxglove services for the ROS services of ``CALLABLE_TYPES`` the bridge finds."""

    def __init__(self, node, server) -> None:
        self.node = node
        self.server = server
        self.clients: dict[str, tuple[Any, Any]] = {}   # name -> (rclpy client, srv class)
        self.empty_requests: set[str] = set()           # services whose request has no field
        self.refused: set[str] = set()                  # said once why it is not served

    def update(self, found: dict[str, str]) -> None:
        """Advertise the services of ``found`` (name -> type) not served yet; withdraw those
        gone (called on the node's executor)."""
        import foxglove

        gone = [name for name in self.clients if name not in found]
        if gone:
            self.server.remove_services(gone)
            for name in gone:
                self.node.destroy_client(self.clients.pop(name)[0])
        added = []
        for name, srvtype in sorted(found.items()):
            if name in self.clients or name in self.refused:
                continue
            try:
                cls = service_class(srvtype)
                request, response = definition(srvtype)
            except (ImportError, AttributeError, OSError, LookupError) as exc:
                self.refused.add(name)
                self.node.get_logger().warning(f"not serving {name} ({srvtype}): {exc}")
                continue
            self.clients[name] = (self.node.create_client(cls, name), cls)
            if not request:  # a client sends just the CDR header (rclpy wants a pad byte)
                self.empty_requests.add(name)

            def schema(part: str, text: str, srvtype: str = srvtype) -> Any:
                return foxglove.MessageSchema(encoding="cdr", schema=foxglove.Schema(
                    name=f"{srvtype}_{part}", encoding="ros2msg", data=text.encode()))

            added.append(foxglove.Service(
                name, schema=foxglove.ServiceSchema(
                    srvtype, request=schema("Request", request),
                    response=schema("Response", response)),
                handler=self.call))
        if added:
            self.server.add_services(added)

    def call(self, request) -> bytes:
        """One client's call (an SDK thread): the ROS service's response, CDR."""
        from rclpy.serialization import deserialize_message, serialize_message

        client, cls = self.clients[request.service_name]
        if request.encoding != "cdr":
            raise ValueError(f"{request.service_name}: encoding {request.encoding!r} "
                             "(only cdr)")
        if not client.service_is_ready():
            raise RuntimeError(f"{request.service_name} is not available (node not running?)")
        if request.service_name in self.empty_requests or not request.payload:
            message = cls.Request()
        else:
            message = deserialize_message(request.payload, cls.Request)
        response = wait_for(client.call_async(message), CALL_TIMEOUT)
        if response is None:
            raise RuntimeError(f"{request.service_name} did not answer within "
                               f"{CALL_TIMEOUT:g} s")
        self.node.get_logger().info(f"{request.service_name} called from Foxglove "
                                    f"(client {request.client_id})")
        return serialize_message(response)
