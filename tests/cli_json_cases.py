"""The CLI JSON pins: one small invocation per command, whose ``--json`` output is frozen in
``tests/data/cli_json/<name>.json`` (see ``tests/test_cli_json.py``).

The pins were written once by running this file as a script against the code *before* the package restructure
(``python tests/cli_json_cases.py OUT_DIR`` with that checkout first on ``PYTHONPATH``), so the test checks that
moving code did not change what a user sees. A change that is meant to move an output regenerates its pin in the
same commit and says why.

``{data}`` is the shared data folder and ``{tmp}`` a scratch folder; ``volatile`` keys (wall-clock timings) are
compared by presence only.
"""

from __future__ import annotations

PCL_RGB = "{data}/pcl/frame_20121214T142255.814212_rgb.tiff"

CASES = {
    "info": {"argv": ["info", "{data}/pcl/five_people.pcd", "--json"]},
    "pcam": {"argv": ["pcam", PCL_RGB, "--json"], "volatile": ["stream"]},
    # the voxel backend depends on the machine (a C++ compiler builds the native kernel; tests/test_voxel_native.py
    # checks its value and the fallback's)
    "planes": {"argv": ["planes", PCL_RGB, "--json"], "volatile": ["voxel_backend", "voxel_backend_reason"]},
    "segment": {"argv": ["segment", PCL_RGB, "--json"]},
    "sweep": {"argv": ["sweep", "--stage", "pcam", PCL_RGB, "--grid", "threshold=30,40", "--out", "{tmp}/sweep.csv",
                       "--json", "--no-progress"],
              "volatile": ["stats", "out"]},
    "localize": {"argv": ["localize", "{data}/carmen/intel-corrected.log.gz", "--particles", "300", "--updates", "5",
                          "--json"]},
    "synth": {"argv": ["synth", "{tmp}/seq", "--scene", "room", "--frames", "2", "--seed", "0", "--size", "80x60",
                       "--json"],
              "volatile": ["seconds", "out_dir"]},
    # reads the folder the synth case wrote
    "calibrate": {"argv": ["calibrate", "{tmp}/seq", "--json"], "after": "synth"},
}


def fill(argv, data, tmp) -> list[str]:
    return [a.format(data=data, tmp=tmp) for a in argv]


if __name__ == "__main__":  # write the pins: python tests/cli_json_cases.py OUT_DIR [DATA] [NAME,NAME]
    import contextlib
    import io
    import json
    import sys
    import tempfile
    from pathlib import Path

    from floorjax.cli import main

    out = Path(sys.argv[1])
    data = sys.argv[2] if len(sys.argv) > 2 else str(Path(__file__).resolve().parents[2] / "shared" / "data")
    only = set(sys.argv[3].split(",")) if len(sys.argv) > 3 else set(CASES)
    only |= {CASES[n]["after"] for n in only if "after" in CASES[n]}
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for name, case in CASES.items():
            if name not in only:
                continue
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                rc = main(fill(case["argv"], data, tmp))
            assert rc == 0, (name, rc)
            text = json.dumps(json.loads(buf.getvalue()), indent=1, sort_keys=True) + "\n"
            text = text.replace(str(data), "{data}").replace(str(tmp), "{tmp}")  # portable pins (test_cli_json)
            (out / f"{name}.json").write_text(text)
            print(name, "ok", file=sys.stderr)
