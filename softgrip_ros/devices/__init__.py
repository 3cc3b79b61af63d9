"""Device links: transports, the wire protocol, clock mapping and reconnection.

Pure Python, no rclpy: real pyserial and smbus2 underneath, small typed interfaces on top so that
drivers and tests can inject fakes.
"""
