"""Drives that are not ours: python-canopen LocalNodes on the EPOS2 EDS standing in for
the wing's drives, and a stranger, for the lane's scan and verify test.

Usage: local_drives.py IFACE EDS SECONDS DRIVES STRANGER
DRIVES: comma-separated node ids, each a LocalNode on EDS with the statusword of an EPOS2
after power-on (0x0140, switch on disabled) and a heartbeat every 100 ms. STRANGER: a node
id answering 0x1000 only. Serves for SECONDS. Prints "serving", then one line per SDO
download any node takes, as it takes it: "download NODE INDEX SUB" (hexadecimal).
"""
import sys
import time

import canopen


def stranger_od():
    od = canopen.ObjectDictionary()
    var = canopen.objectdictionary.ODVariable("Device type", 0x1000)
    var.data_type = canopen.objectdictionary.UNSIGNED32
    var.access_type = "ro"
    var.default = 0x00020192
    od.add_object(var)
    return od


def main():
    iface, eds, seconds = sys.argv[1], sys.argv[2], float(sys.argv[3])
    drives = [int(n) for n in sys.argv[4].split(",")]
    stranger = int(sys.argv[5])
    net = canopen.Network()
    net.connect(interface="socketcan", channel=iface)
    try:
        for node_id in drives + [stranger]:
            od = canopen.import_od(eds, node_id) if node_id in drives else stranger_od()
            node = canopen.LocalNode(node_id, od)
            net.add_node(node)

            def log(index, subindex, od, data, node_id=node_id):
                print(f"download {node_id} {index:04X} {subindex:02X}", flush=True)

            if node_id in drives:
                node.sdo[0x6041].raw = 0x0140
                node.nmt.state = "PRE-OPERATIONAL"
                node.nmt.start_heartbeat(100)
            node.add_write_callback(log)
        print("serving", flush=True)
        time.sleep(seconds)
    finally:
        net.disconnect()


main()
