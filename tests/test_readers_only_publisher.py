"""``ReadersOnlyPublisher`` (the rig's sample publishers): nothing is sent while no DDS reader
is matched, every sample from shortly after a reader matches is sent to it, and sending stops
again once the reader is gone. Two rclpy contexts of this process on the test's domain: two
DDS participants, discovery and matching as between processes."""

from __future__ import annotations

import time

from conftest import ProbeNode
from std_msgs.msg import Float64

from clutch_msgs_config import interface as itf
from clutch_msgs_config.publishers import LOOK_INTERVAL, ReadersOnlyPublisher

TOPIC = "/clutch_rig/test_readers_only"


def test_samples_go_out_only_while_a_reader_is_matched(procs):
    writer, reader = ProbeNode(procs.domain, "writer"), ProbeNode(procs.domain, "reader")
    try:
        qos = itf.ros_qos(itf.PUBLISH_QOS)
        publisher = ReadersOnlyPublisher(writer.node.create_publisher(Float64, TOPIC, qos))
        for k in range(200):
            publisher.publish(Float64(data=float(k)))
        assert publisher.skipped == 200 and publisher.get_subscription_count() == 0

        got: list[float] = []
        subscription = reader.node.create_subscription(Float64, TOPIC,
                                                       lambda m: got.append(m.data), qos)
        assert writer.spin_until(lambda: publisher.get_subscription_count() == 1, 10.0)
        time.sleep(2 * LOOK_INTERVAL)  # the publisher's next look sees the reader
        for k in range(200, 300):
            publisher.publish(Float64(data=float(k)))
        assert reader.spin_until(lambda: len(got) >= 100, 10.0)
        assert got == [float(k) for k in range(200, 300)] and publisher.skipped == 200

        reader.node.destroy_subscription(subscription)
        assert writer.spin_until(lambda: publisher.get_subscription_count() == 0, 10.0)
        time.sleep(2 * LOOK_INTERVAL)
        for k in range(300, 350):
            publisher.publish(Float64(data=float(k)))
        assert publisher.skipped == 250
    finally:
        reader.close()
        writer.close()
