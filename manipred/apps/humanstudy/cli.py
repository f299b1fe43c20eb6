"""``manipred humanstudy make | serve | score`` (see ``manipred.apps.humanstudy``)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

from jsonargparse import ArgumentParser

from manipred.core.errors import ConfigError

USAGE = """usage: manipred humanstudy <make|serve|score> [options]

  make --data ROOT --out DIR [--objects O ...] [--participants N] [--segments-per-participant 40]
       [--offsets -10 0 10 25] [--feedback --sets 4] [--seed S] [--tracker camshift|mediapipe|boxes] [--fps 15]
                               build a study folder (study.json + index.html + clips)
  serve DIR [--port 8000]      serve a study folder on 127.0.0.1 (the page also works from file://)
  score DIR RESPONSES... [--model RUN] [--out FILE]
                               accuracy per object/action/offset (Wilson 95% CIs), learning across sets,
                               and a model run on the same segments (Markdown + PNG + JSON)
"""


def _parser(cmd: str, description: str) -> ArgumentParser:
    return ArgumentParser(prog=f"manipred humanstudy {cmd}", description=description, exit_on_error=True)


def make(argv: list[str]) -> int:
    from manipred.apps.humanstudy.make import make_study

    p = _parser("make", "Build a human-study folder: training demos + balanced segments cut at offsets from the "
                        "touching point, per participant, and the static study page.")
    p.add_argument("--data", required=True, help="dataset root (with videos)")
    p.add_argument("--out", required=True, help="study folder to write (new, empty, or an earlier study)")
    p.add_argument("--objects", nargs="+", default=None,
                   help="objects to study (default: cup sponge spoon if present, else all)")
    p.add_argument("--participants", type=Optional[int], default=None,
                   help="number of participant designs P01..PNN (default: the paper's 18, or 5 with --feedback)")
    p.add_argument("--segments-per-participant", type=int, default=40,
                   help="test segments per participant, object and set (a multiple of actions x offsets)")
    p.add_argument("--offsets", type=int, nargs="+", default=[-10, 0, 10, 25],
                   help="frame offsets from the touching point where segments end")
    p.add_argument("--feedback", action="store_true", help="show the correct answer after each trial")
    p.add_argument("--sets", type=Optional[int], default=None,
                   help="sets per object (default 4 with --feedback, else 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tracker", default="camshift", help="tracker for the hand patches (as the feature cache): "
                   "camshift, mediapipe (learned, needs manipred[hands]) or boxes")
    p.add_argument("--crop-side", type=Optional[int], default=None, help="fixed crop side in px (CropConfig.side)")
    p.add_argument("--crop-scale", type=float, default=1.6, help="crop side / larger box side (CropConfig.scale)")
    p.add_argument("--size", type=int, default=224, help="displayed patch size in px")
    p.add_argument("--quality", type=int, default=80, help="JPEG quality of the frames")
    p.add_argument("--fps", type=float, default=15.0, help="playback frame rate")
    p.add_argument("--replay", action="store_true", help="allow replaying a test segment (default: plays once)")
    p.add_argument("--train-per-action", type=int, default=1, help="full-length training demos per action")
    p.add_argument("--max-frames", type=Optional[int], default=None,
                   help="segments show at most this many frames before their cut (default: from frame 0)")
    p.add_argument("--name", default=None, help="study title shown on the page")
    kw = p.parse_args(argv).as_dict()  # the options are make_study's arguments, but for the crop
    crop = {"side": kw.pop("crop_side"), "scale": kw.pop("crop_scale")}
    path = make_study(kw.pop("data"), kw.pop("out"), crop=crop, **kw)
    study = json.loads(path.read_text())
    n_trials = sum(len(p["trials"]) for p in study["participants"])
    print(f"wrote {path.parent}: {len(study['participants'])} participant(s), {n_trials} trials, "
          f"{len(study['segments'])} distinct segments, objects {', '.join(study['settings']['objects'])}"
          + (f", {study['repeats']} repeated segment(s) across sets" if study["repeats"] else ""))
    print(f"open {path.parent.resolve() / 'index.html'} in a browser, or: manipred humanstudy serve {path.parent}")
    return 0


def serve(argv: list[str]) -> int:
    from manipred.apps.humanstudy.serve import make_server
    from manipred.apps.webpage import serve as page

    p = _parser("serve", "Serve a study folder on 127.0.0.1 with http.server.")
    p.add_argument("dir", help="study folder")
    p.add_argument("--port", type=int, default=8000, help="port (0: any free port)")
    a = p.parse_args(argv)
    srv = make_server(a.dir, a.port)
    page.run(srv, f"serving {a.dir} at {page.url_of(srv)} (Ctrl-C to stop)")
    return 0


def score(argv: list[str]) -> int:
    from manipred.apps.humanstudy.score import markdown, plot, score_study
    from manipred.core.io import write_json, write_text

    p = _parser("score", "Score responses files: accuracy per object, action, offset (Wilson 95% CIs), learning "
                         "across sets, and a model run on the same segments.")
    p.add_argument("dir", help="study folder")
    p.add_argument("responses", nargs="+", help="responses JSON files downloaded from the page")
    p.add_argument("--model", default=None, help="run directory with predictions.npz (or the .npz)")
    p.add_argument("--out", default=None, help="Markdown report (default DIR/score.md); also writes .png and .json")
    a = p.parse_args(argv)
    res = score_study(a.dir, a.responses, a.model)
    text = markdown(res)
    out = Path(a.out or Path(a.dir) / "score.md")
    write_text(out, text)
    write_json(out.with_suffix(".json"), res)
    png = plot(res, out.with_suffix(".png"))
    print(text)
    print(f"wrote {out}, {out.with_suffix('.json')}, {png}")
    return 0


SUBCOMMANDS = {"make": make, "serve": serve, "score": score}


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if argv else 2
    cmd = SUBCOMMANDS.get(argv[0])
    if cmd is None:
        raise ConfigError(f"unknown humanstudy command {argv[0]!r} (valid: make, serve, score)")
    return cmd(argv[1:])
