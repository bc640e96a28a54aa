"""A python-canopen SDO server (LocalNode) answering 0x1000:00, for the lane's benchmark:
morphd's SDO client against a server that is not ours.

Usage: sdo_server.py IFACE NODE SECONDS
Serves for SECONDS, then exits.
"""
import sys
import time

import canopen


def main():
    iface, node_id, seconds = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    od = canopen.ObjectDictionary()
    var = canopen.objectdictionary.ODVariable("Device type", 0x1000)
    var.data_type = canopen.objectdictionary.UNSIGNED32
    var.access_type = "ro"
    var.default = 0x00020192
    od.add_object(var)
    net = canopen.Network()
    net.connect(interface="socketcan", channel=iface)
    try:
        node = canopen.LocalNode(node_id, od)
        net.add_node(node)
        print("serving", flush=True)
        time.sleep(seconds)
    finally:
        net.disconnect()


main()
