"""Copy the first N insertions of a dataset: the snapshot a training of the configure loop
saw when it started on N insertions (``vsdata verify`` checks the copy).

    python results/configure/snapshot.py SRC DST N
"""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path


def main() -> None:
    """Copy the insertions and the manifest's entries for them; the hashes stay valid."""
    src, dst, n = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
    if dst.exists():
        raise SystemExit(f"{dst} exists")
    manifest = json.loads((src / "manifest.json").read_text())
    keep = sorted(manifest["insertions"])[:n]
    (dst / "insertions").mkdir(parents=True)
    for name in keep:
        shutil.copytree(src / "insertions" / name, dst / "insertions" / name)
    shutil.copy(src / "info.json", dst / "info.json")
    manifest["insertions"] = {name: manifest["insertions"][name] for name in keep}
    manifest["splits"] = {}
    (dst / "manifest.json").write_text(json.dumps(manifest, indent=1))
    print(f"{dst}: {keep[0]} .. {keep[-1]}")


if __name__ == "__main__":
    main()
