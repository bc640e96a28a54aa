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
        # A software-emulated guest on a noisy host stalls for seconds at times (the
        # lane's own budgets for morphd are 3 s): 5 s.
        node.sdo.RESPONSE_TIMEOUT = 5.0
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
        # The gains are INTEGER16 on an EPOS2 (python-canopen reads the type from the EDS).
        node.sdo[0x60F6][2].raw = 66
        if node.sdo[0x60F6][2].raw != 66 or node.sdo[0x60F6][2].od.data_type != canopen.objectdictionary.INTEGER16:
            sys.exit("FAIL write/read 0x60F6:02 as INTEGER16")
        print("ok   write and read back 0x60F6:02 = 66 (INTEGER16)")
        # An EPOS2 lists expedited and segmented SDO only: a block initiate is refused.
        def block_upload():
            with node.sdo.open(0x1008, 0, "rb", block_transfer=True) as f:
                f.read()
        expect_abort("block upload refused, as an EPOS2 does", 0x05040001, block_upload)
        def block_download():
            with node.sdo.open(0x60F6, 2, "wb", size=2, block_transfer=True) as f:
                f.write((66).to_bytes(2, "little"))
        expect_abort("block download refused, as an EPOS2 does", 0x05040001, block_download)
        expect_abort("value too high 0x6410:05 = 6000", 0x06090031, lambda: setattr(node.sdo[0x6410][5], "raw", 6000))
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
