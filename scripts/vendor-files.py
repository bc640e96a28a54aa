"""Loads EDS files we did not write in both `morphd od check --json` and python-canopen
and compares their object and entry counts. Exit 1 on any difference.

Usage: vendor-files.py MORPHD FILE...

python-canopen builds only sub-indices 0 and 1 of a CompactSubObj array (the rest on
demand), unless a [xxxxName] section names them: those missing entries are counted from
the file's CompactSubObj, and said.
"""
import configparser
import json
import subprocess
import sys

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable


def python_counts(path):
    od = canopen.import_od(path)
    objects = entries = 0
    for obj in od.values():
        objects += 1
        entries += 1 if isinstance(obj, ODVariable) else len(obj.subindices)
    # Entries python-canopen leaves to be made on demand.
    ini = configparser.RawConfigParser(strict=False)
    ini.optionxform = str
    ini.read(path, encoding="latin-1")
    on_demand = 0
    for section in ini.sections():
        if len(section) == 4 and ini.has_option(section, "CompactSubObj"):
            n = int(ini.get(section, "CompactSubObj"), 0)
            obj = od.get(int(section, 16))
            if isinstance(obj, (ODArray, ODRecord)):
                on_demand += max(0, n + 1 - len(obj.subindices))
    return objects, entries, on_demand


def main():
    morphd, files = sys.argv[1], sys.argv[2:]
    out = subprocess.run([morphd, "od", "check", "--json", *files], capture_output=True, text=True)
    reports = json.loads(out.stdout)
    failed = False
    for path, r in zip(files, reports):
        objects, entries, on_demand = python_counts(path)
        if not r["ok"]:
            print(f"DIFFERENT {path}: morphd refuses it: {r['error']}; python-canopen reads {objects} objects")
            failed = True
            continue
        same = r["objects"] == objects and r["entries"] == entries + on_demand
        word = "same" if same else "DIFFERENT"
        print(
            f"{word} {path}: morphd {r['objects']} objects, {r['entries']} entries ({len(r['warnings'])} warnings);"
            f" python-canopen {objects} objects, {entries} entries + {on_demand} made on demand"
        )
        for w in r["warnings"]:
            print(f"    morphd warning: line {w['line']}: {w['message']}")
        failed |= not same
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
