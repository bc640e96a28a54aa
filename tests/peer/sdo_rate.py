"""python-canopen's SDO upload rate, for the lane's comparison with `morphd bench sdo`.

Usage: sdo_rate.py IFACE NODE COUNT
Reads 0x1000:00 COUNT times (after one warm-up read) with node.sdo.upload and prints one
JSON line: {"round_trips_per_s": X, "cpu_us_per_round_trip": Y} (Y: the process's CPU
time, all its threads, as `morphd bench sdo` counts its own).
"""
import json
import sys
import time

import canopen


def main():
    iface, node_id, count = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    net = canopen.Network()
    net.connect(interface="socketcan", channel=iface)
    try:
        node = canopen.RemoteNode(node_id, canopen.ObjectDictionary())
        net.add_node(node)
        # A software-emulated guest on a noisy host stalls for seconds at times (the
        # lane's own budgets for morphd are 3 s): 5 s.
        node.sdo.RESPONSE_TIMEOUT = 5.0
        node.sdo.upload(0x1000, 0)
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(count):
            node.sdo.upload(0x1000, 0)
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        print(json.dumps({"round_trips_per_s": count / dt, "cpu_us_per_round_trip": cpu * 1e6 / count}))
    finally:
        net.disconnect()


main()
