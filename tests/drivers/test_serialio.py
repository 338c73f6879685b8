"""The serial transport on pyserial URLs: lines both ways, timeouts and lost
ports with the bytes of the last exchange in the message. No wall-clock
waits: timeouts are asked for at 0 s where nothing will come."""

import os

import pytest

from drivers.errors import DeviceTimeout, Disconnected
from drivers.serialio import SerialLink


def test_loopback_lines_and_terminators():
    with SerialLink("loop://", terminator=b"\r\n", name="smc") as link:
        assert link.exchange("1TP") == "1TP"  # loop:// echoes what is sent
        link.write(b"1TS000033\r\n1TP12.5\r\n")
        assert link.read_line(0) == "1TS000033" and link.read_line(0) == "1TP12.5"


def test_no_reply_is_a_timeout_naming_the_exchange():
    with SerialLink("loop://", name="grbl") as link:
        link.write(b"partial without end")  # echoed back, but no terminator ever comes
        with pytest.raises(DeviceTimeout, match=r"grbl.*no complete reply within 0 s.*partial without end"):
            link.read_line(0)


def test_a_real_device_node_through_a_pseudo_terminal():
    master, slave = os.openpty()
    try:
        with SerialLink(os.ttyname(slave), name="pty") as link:
            os.write(master, b"ok\nerror:9\n")
            assert link.read_line(0.5) == "ok" and link.read_line(0.5) == "error:9"
            link.write_line("$$")
            assert os.read(master, 16) == b"$$\n"
    finally:
        os.close(master)
        os.close(slave)


def test_a_port_that_cannot_be_opened_or_is_closed():
    with pytest.raises(Disconnected, match="cannot open /dev/does-not-exist"):
        SerialLink("/dev/does-not-exist").open()
    link = SerialLink("loop://")
    with pytest.raises(Disconnected, match="is not open"):
        link.read_line(0)
