"""``tapeid export``: a design's discrete controller as it runs, for a real rig's controller.

Writes into the ``-o`` folder ``controller.json`` (schema ``tapeid-controller/1``: the biquad
sections per loop, the decoupling with its radius table, the scheduling rule, the radius
estimate and the friction bias; `tapeid.control._export`), ``controller.h`` (the same numbers as
``static const float`` data with the sample rate and a version stamp, the state struct and the
prototypes of ``tapeid_init`` and ``tapeid_step``), ``controller.c`` (the step a drive runs:
single-precision C99, no allocation, ``<math.h>`` only; `tapeid.control._ccode`), ``replay.c``
(a host program that runs a logged run through the step) and ``reference.py`` (a plain-numpy
implementation of the difference equations that reads ``controller.json``, the C's readable twin).
"""

from __future__ import annotations

import argparse

from tapeid.atomic import dumps_json
from tapeid.commands._common import add_output_folder

OUTPUT_FILES = ("controller.json", "controller.h", "controller.c", "replay.c", "reference.py")


def register(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("export", help="a design's discrete controller as JSON, C (header and step) and numpy code",
                              description=__doc__.splitlines()[0])
    p.add_argument("--design", required=True, help="controller design file (tapeid-design/1), e.g. design/paper.toml")
    add_output_folder(p, "controller.json, controller.h, controller.c, replay.c, reference.py", "the files written")
    p.set_defaults(func=cmd_export)
    return p


def reference_source() -> str:
    """``reference.py``: `ReferenceController` as a standalone module (numpy only)."""
    import inspect

    from tapeid.control import CONTROLLER_SCHEMA, ReferenceController

    return ('"""Plain-numpy reference of the exported controller (tapeid-controller/1), written by tapeid export.\n\n'
            'Usage: ctl = ReferenceController(json.load(open("controller.json")), r1_0, r2_0);\n'
            'xc, u = ctl.step(xc, [count1, count2, T_meas, r1, r2], [v_ref, T_ref], [d1, d2]).\n"""\n\n'
            "import math\nfrom typing import Any, Mapping, Sequence\n\nimport numpy as np\n\n"
            f"CONTROLLER_SCHEMA = {CONTROLLER_SCHEMA!r}\nParameterError = ValueError\n\n\n"
            + inspect.getsource(ReferenceController))


def cmd_export(args: argparse.Namespace) -> int:
    from pathlib import Path

    from tapeid import outputs
    from tapeid.control import c_header, c_replay, c_source, export_design, json_text, load_design

    with outputs.claim_folder("-o", args.output, OUTPUT_FILES, overwrite=args.overwrite,
                              inputs=[args.design]) as out:
        doc = export_design(load_design(args.design))
        out = Path(out)
        texts = {"controller.json": json_text(doc), "controller.h": c_header(doc), "controller.c": c_source(doc),
                 "replay.c": c_replay(), "reference.py": reference_source()}
        with outputs.publish(out) as pub:  # each file recorded in out's manifest before it is in place
            for name, text in texts.items():
                pub.write_text(name, text)
        files = [str(out / n) for n in OUTPUT_FILES]
    if args.json:
        summary = {"design": doc["design"], "sample_rate_hz": doc["sample_rate_hz"], "files": files}
        print(dumps_json(summary, what="tapeid export --json"), end="")
    else:
        sec = ", ".join(f"{k} {len(v['sections'])} sections" for k, v in doc["loops"].items())
        print(f"controller '{doc['design']}' at {doc['sample_rate_hz']:g} Hz ({sec})")
        for f in files:
            print(f"wrote {f}")
    return 0
