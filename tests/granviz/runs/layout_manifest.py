"""The dataset manifest of a run file: what ``test_default_layout`` compares.

``manifest(path)`` lists every dataset of a run file outside the
checkpoint slots: its dtype, shape, maxshape, chunks, the SHA-256 of its
values, and which datasets are one object (H5MD's shared step/time).

Regenerate the reference (only when a change of the default run files is
intended, and say so in the commit)::

    python -m tests.granviz.runs.layout_manifest
"""

import hashlib
import json
import os
import sys

#: no flush by wall clock (after 60 s by default): a run that compiles numba kernels
#: first can take longer, and an extra flush changes /granviz/commit's sequence
_NO_WALL_FLUSH = ["--flush-seconds", "1e9"]
#: The default runs the reference holds: ``granviz run`` arguments.
RUNS = {
    # every rest projected at once, as when the reference was made: deferred
    # rests (the default since) change the trajectory, not the layout
    "run_preset_b": ["--preset", "b", "--t-end", "30", "--rest-overlap", "0", *_NO_WALL_FLUSH],
    "run_preset_a_wall": ["--preset", "a", "--wall", "--t-end", "9", *_NO_WALL_FLUSH],
    # the reproduce runs' frame interval (granviz.runs.campaign.POSITION_EVERY)
    "run_preset_c_frames_15": ["--preset", "c", "--t-end", "45", "--position-every", "15",
                               *_NO_WALL_FLUSH],
}

REFERENCE = os.path.join(os.path.dirname(__file__), "data", "default_layout.json")


def manifest(path):
    """{dataset name: {dtype, shape, maxshape, chunks, sha256, same_as}} of a run file."""
    import h5py
    import numpy as np

    out, ids = {}, {}

    def walk(group, prefix):
        for key in group:
            name = prefix + key
            obj = group[key]
            if isinstance(obj, h5py.Group):
                if name != "granviz/checkpoint":
                    walk(obj, name + "/")
                continue
            data = np.ascontiguousarray(obj[()])
            out[name] = {"dtype": str(obj.dtype), "shape": list(obj.shape),
                         "maxshape": [None if m is None else int(m) for m in obj.maxshape]
                         if obj.maxshape else None,
                         "chunks": list(obj.chunks) if obj.chunks else None,
                         "sha256": hashlib.sha256(data.tobytes()).hexdigest(),
                         "same_as": ids.setdefault(hash(obj.id), name)}

    with h5py.File(path, "r") as f:
        walk(f, "")
    return out


def main():
    import subprocess
    import tempfile

    ref = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, args in RUNS.items():
            out = os.path.join(tmp, name + ".h5")
            subprocess.run([sys.executable, "-m", "granviz", "run", *args, "--out", out,
                            "--no-progress"], check=True, capture_output=True)
            ref[name] = manifest(out)
    with open(REFERENCE, "w") as fh:
        json.dump(ref, fh, indent=1, sort_keys=True)
    print(f"wrote {REFERENCE}")


if __name__ == "__main__":
    main()
