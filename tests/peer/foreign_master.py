"""Another master on the bus: python-canopen acting on a drive behind morphd's back.

Usage: foreign_master.py IFACE EDS NODE enable
       foreign_master.py IFACE EDS NODE move COUNTS

enable: CiA 402 shutdown, switch on, enable operation (0x6040 := 6, 7, 0x0F) over SDO.
move:   a new profile-position target COUNTS beyond the drive's position (0x607A), then
        a new-set-point edge with change-immediately (0x6040 := 0x0F, 0x3F) over SDO.
Prints what it did; exits non-zero, saying why, if the drive refused.
"""
import sys
import time

import canopen


def main():
    iface, eds, node_id, action = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
    net = canopen.Network()
    net.connect(interface="socketcan", channel=iface)
    try:
        node = canopen.RemoteNode(node_id, eds)
        net.add_node(node)
        node.sdo.RESPONSE_TIMEOUT = 2.0
        if action == "enable":
            for cw in (0x06, 0x07, 0x0F):
                node.sdo[0x6040].raw = cw
            print(f"enabled node {node_id}: statusword 0x{node.sdo[0x6041].raw:04X}")
        elif action == "move":
            delta = int(sys.argv[5])
            pos = node.sdo[0x6064].raw
            node.sdo[0x607A].raw = pos + delta
            node.sdo[0x6040].raw = 0x0F
            node.sdo[0x6040].raw = 0x3F
            time.sleep(0.2)
            print(f"moved node {node_id}: target {pos + delta} from {pos}; 0.2 s later at {node.sdo[0x6064].raw}")
        else:
            sys.exit(f"unknown action {action!r}: enable or move")
    except canopen.SdoAbortedError as e:
        sys.exit(f"FAIL: the drive refused: abort 0x{e.code:08X}")
    finally:
        net.disconnect()


if __name__ == "__main__":
    main()
