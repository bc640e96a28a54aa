"""Another master on the bus: python-canopen acting on a drive behind morphd's back.

Usage: foreign_master.py IFACE EDS NODE enable
       foreign_master.py IFACE EDS NODE move COUNTS
       foreign_master.py IFACE EDS NODE write INDEX SUB VALUE

enable: CiA 402 shutdown, switch on, enable operation (0x6040 := 6, 7, 0x0F) over SDO.
move:   a new profile-position target COUNTS beyond the drive's position (0x607A), then
        a new-set-point edge with change-immediately (0x6040 := 0x0F, 0x3F) over SDO.
write:  one object (INDEX and SUB in hexadecimal) := VALUE, typed from the EDS.
Prints what it did; exits non-zero, saying why, if the drive refused.

morphd answers a drive powered behind its back with a quick stop over SDO at once, on the
drive's one SDO channel, which this master shares: a reply of morphd's transfer can then
reach this client (python-canopen: "Unexpected response"). Once the first write went
through, such a clash ends the sequence and is printed, not an error: morphd's reaction
is what the test checks.
"""
import sys

import canopen


def main():
    iface, eds, node_id, action = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
    net = canopen.Network()
    net.connect(interface="socketcan", channel=iface)
    try:
        node = canopen.RemoteNode(node_id, eds)
        net.add_node(node)
        # A software-emulated guest on a noisy host stalls for seconds at times (the
        # lane's own budgets for morphd are 3 s): 5 s.
        node.sdo.RESPONSE_TIMEOUT = 5.0

        def write(index, value):
            node.sdo[index].raw = value

        if action == "enable":
            steps = [(f"0x6040 := 0x{cw:02X}", write, (0x6040, cw)) for cw in (0x06, 0x07, 0x0F)]
        elif action == "move":
            pos = node.sdo[0x6064].raw
            target = pos + int(sys.argv[5])
            steps = [(f"0x607A := {target} (from {pos})", write, (0x607A, target)),
                     ("0x6040 := 0x0F", write, (0x6040, 0x0F)),
                     ("0x6040 := 0x3F", write, (0x6040, 0x3F))]
        elif action == "write":
            index, sub, value = int(sys.argv[5], 16), int(sys.argv[6], 16), int(sys.argv[7], 0)
            def write_sub(index, sub, value):
                node.sdo[index][sub].raw = value
            steps = [(f"0x{index:04X}:{sub:02X} := {value}", write_sub, (index, sub, value))]
        else:
            sys.exit(f"unknown action {action!r}: enable, move or write")
        for k, (what, fn, args) in enumerate(steps):
            try:
                fn(*args)
            except canopen.SdoCommunicationError as e:
                if k == 0:
                    raise
                print(f"node {node_id}: stopped before {what}: the SDO channel is busy with the other master ({e})")
                return
            print(f"node {node_id}: {what}")
    except canopen.SdoAbortedError as e:
        sys.exit(f"FAIL: the drive refused: abort 0x{e.code:08X}")
    finally:
        net.disconnect()


if __name__ == "__main__":
    main()
