"""An independent CANopen peer: python-canopen against the simulated EPOS2 on SocketCAN.

Usage: canopen_peer.py IFACE EDS NODE
Reads and writes over SDO, checks abort codes, and takes the drive to OPERATION ENABLED
with python-canopen's BaseNode402. Exits non-zero, saying what failed, on any mismatch.
"""
import sys
import time

import canopen


def expect_abort(what, code, fn):
    try:
        fn()
    except canopen.SdoAbortedError as e:
        if e.code != code:
            sys.exit(f"FAIL {what}: abort 0x{e.code:08X}, expected 0x{code:08X}")
        print(f"ok   {what}: abort 0x{e.code:08X}")
        return
    sys.exit(f"FAIL {what}: no abort, expected 0x{code:08X}")


def main():
    iface, eds, node_id = sys.argv[1], sys.argv[2], int(sys.argv[3])
    net = canopen.Network()
    net.connect(interface="socketcan", channel=iface)
    try:
        node = canopen.BaseNode402(node_id, eds)
        net.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 2.0
        checks = [
            ("device type", node.sdo[0x1000].raw, 0x00020192),
            ("vendor id", node.sdo[0x1018][1].raw, 0xFB),
            ("device name (segmented upload)", node.sdo[0x1008].raw, "EPOS2"),
        ]
        for what, got, want in checks:
            if got != want:
                sys.exit(f"FAIL {what}: {got!r}, expected {want!r}")
            print(f"ok   {what}: {got!r}")
        node.sdo[0x60F6][1].raw = 359
        if node.sdo[0x60F6][1].raw != 359:
            sys.exit("FAIL write/read 0x60F6:01")
        print("ok   write and read back 0x60F6:01 = 359")
        with node.sdo.open(0x1008, 0, "rb", block_transfer=True) as f:
            got = f.read()
        if got != b"EPOS2":
            sys.exit(f"FAIL block upload of 0x1008: {got!r}")
        print("ok   block upload (CRC) of 0x1008: b'EPOS2'")
        with node.sdo.open(0x60F6, 2, "wb", size=2, block_transfer=True) as f:
            f.write((658).to_bytes(2, "little"))
        if node.sdo[0x60F6][2].raw != 658:
            sys.exit("FAIL block download of 0x60F6:02")
        print("ok   block download (CRC) of 0x60F6:02 = 658")
        expect_abort("value too high 0x60F9:01 = 65355", 0x06090031, lambda: setattr(node.sdo[0x60F9][1], "raw", 65355))
        expect_abort("no object 0x5000", 0x06020000, lambda: node.sdo.upload(0x5000, 0))
        expect_abort("no sub-index 0x60F6:09", 0x06090011, lambda: node.sdo.upload(0x60F6, 9))
        expect_abort("write read-only 0x6041", 0x06010002, lambda: node.sdo.download(0x6041, 0, b"\x00\x00"))
        expect_abort("length too high 0x60F6:01", 0x06070012, lambda: node.sdo.download(0x60F6, 1, b"\x01\x00\x00\x00"))
        node.nmt.state = "PRE-OPERATIONAL"
        node.setup_402_state_machine()
        node.nmt.state = "OPERATIONAL"
        time.sleep(0.2)
        node.state = "OPERATION ENABLED"
        sw = node.sdo[0x6041].raw
        if node.state != "OPERATION ENABLED" or sw & 0x6F != 0x27:
            sys.exit(f"FAIL BaseNode402: state {node.state}, statusword 0x{sw:04X}")
        print(f"ok   BaseNode402 took the drive to OPERATION ENABLED (statusword 0x{sw:04X})")
        node.state = "SWITCH ON DISABLED"
        print("ok   and back to SWITCH ON DISABLED")
    finally:
        net.disconnect()
    print("python-canopen peer: all checks passed")


if __name__ == "__main__":
    main()
