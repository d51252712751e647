"""Open episode recordings in the Viser web app: scrub through the steps, toggle layers, and ask the
model what it imagines from any view (drag the camera gizmo or use your browser's camera).

With no PATH the bundled sample episode (recordings/sim-episode/episode.mcap) opens. A PATH that is
a recorded session (a ROS 2 bag in MCAP) is replayed through the engine first (--policy, --bbox).
A PATH that is an `acevis eval --out` folder (it holds episodes.csv) opens the evaluation: its
episodes as a sortable, filterable table (e.g. "ace-nbv failures"), its result plots; a click on
a row replays that episode's recording (--log failures|all), or re-runs that seed with logging
first when it was not recorded (seeded: the same episode); two policies on one seed side by side.
The app binds 127.0.0.1 unless --host says otherwise, and prints its URL. Several PATHs open
together (a dropdown picks one); a file that cannot be read is named with the reason.

Access: with --token TOKEN, or whenever --host is not loopback (a random token is then made for
this start), every request without the token is refused (403) before viser sees it: no page, no
WebSocket, so no scene and no 'imagine' for anyone without it. The printed URL carries the token
(?token=...); the page keeps it in a cookie. The token crosses the network in clear text (plain
HTTP): beyond a trusted network, use an SSH tunnel instead (ssh -L PORT:127.0.0.1:PORT HOST).

examples:
  acevis view out/ep0/episode.mcap                 one run (the file, or its folder)
  acevis view out/a/episode.mcap out/b/episode.mcap   compare two runs
  acevis view                                      the bundled sample episode
  acevis view recordings/session.mcap --policy fixed-traj   a recorded session (bbox from the bag)
  acevis view out/ep0 --port 8090 --host 0.0.0.0   serve to the local network (behind a generated token)
  acevis view out/ep0 --token my-long-secret       a token of your choosing (also on 127.0.0.1)
  acevis view out/eval                             browse an evaluation (acevis eval --out out/eval)
"""

from __future__ import annotations

import argparse
import sys

from acevis.viewer.paths import resolve_paths


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("paths", nargs="*", metavar="PATH",
                   help="episode recordings (.mcap written by `acevis run`, or a run folder), or one `acevis eval` "
                        "output folder; default: the sample")
    from acevis.viewer.access import port_number

    p.add_argument("--port", type=port_number, default=8080, help="port (default 8080; the next free one if taken)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--token", default=None, help="serve only to requests carrying this token (8-128 characters "
                   "A-Z a-z 0-9 . _ ~ -); default: none on loopback, a generated one on any other --host")
    p.add_argument("--shared", action="store_true",
                   help="every tab follows the others' step and recording (default: each tab is its own session; a tab "
                   "can still tick 'share step and recording with other tabs')")
    p.add_argument("--checkpoint", default=None, help="ACE-NBV checkpoint for 'imagine' (default: the shipped one)")
    p.add_argument("--device", default="cpu", help="torch device for the model (cpu or cuda)")
    p.add_argument("--no-model", action="store_true", help="do not load the model (information gain only)")
    p.add_argument("--source", default=None, metavar="MODULE:FACTORY",
                   help="for an evaluation run on your own MODULE:FACTORY source: re-runs of its episodes may import "
                        "it (a folder's config.json never chooses code to run; it must name the same source)")
    bag = p.add_argument_group("recorded sessions (a PATH that is a ROS 2 bag: the engine runs on its frames)")
    bag.add_argument("--bbox", default=None, help="target bbox x0,y0,z0,x1,y1,z1 in the base frame (metres); "
                     "default: the one stored in the bag")
    bag.add_argument("--policy", default="breyer-ig", help="policy to run on the session (default breyer-ig)")
    bag.add_argument("--allow-truncated", action="store_true",
                     help="replay the frames before the damage of a truncated or corrupt bag (warns how much is "
                     "dropped); without it such a bag is refused (repair it with `acevis recover PATH`)")


def _trusted_source(text: str | None, evaluation: object) -> str | int | None:
    """The ``--source`` the user passed, checked: it imports, and it is the evaluation's own source
    (else 2 with a one-line error; None without ``--source``)."""
    if text is None:
        return None
    from acevis.eval.runner import EVAL_SOURCE_KINDS
    from acevis.sources import SourceSpecError, parse_source

    try:
        spec = parse_source(text, EVAL_SOURCE_KINDS)
    except SourceSpecError as e:
        print(f"acevis view: error: --source: {e}", file=sys.stderr)
        return 2
    ident = getattr(evaluation, "config", {}).get("identity") or {}
    recorded = str(ident.get("source", "sim"))
    if spec.text != recorded.strip():
        print(f"acevis view: error: --source {text!r} is not the source the evaluation ran on ({recorded!r})",
              file=sys.stderr)
        return 2
    return spec.text


def main(args: argparse.Namespace) -> int:
    from rich.console import Console

    from acevis.viewer.episodes import RecordingError, is_bag, open_path

    console = Console(stderr=True)
    from acevis.config import check_device
    from acevis.viewer.access import check_host, check_token, is_loopback, new_token

    check_device(args.device)  # ConfigError: one line (acevis.cli)
    check_host(args.host)

    token = args.token
    if token is not None:
        try:
            check_token(token)
        except ValueError as e:
            print(f"acevis view: error: {e}", file=sys.stderr)
            return 2
    elif not is_loopback(args.host):
        token = new_token()
    from acevis.viewer.evaluation import EvalFolder, EvalFolderError, is_eval_folder

    evals = [p for p in args.paths if is_eval_folder(p)]
    if len(evals) > 1:
        print(f"acevis view: one evaluation folder at a time (got {', '.join(evals)})", file=sys.stderr)
        return 2
    evaluation = None
    if evals:
        try:
            with console.status(f"reading the evaluation {evals[0]} ..."):
                evaluation = EvalFolder(evals[0])
        except EvalFolderError as e:
            print(f"acevis view: {e}", file=sys.stderr)
            return 2
        trust = _trusted_source(args.source, evaluation)
        if isinstance(trust, int):
            return trust
        n_rec = sum(1 for r in evaluation.rows if r.recording is not None)
        console.print(f"evaluation {evals[0]}: {len(evaluation.rows)} episodes of {', '.join(evaluation.policies)}; "
                      f"{n_rec} recorded")
    rest = [p for p in args.paths if p not in evals]
    paths, note = resolve_paths(rest) if rest or evaluation is None else ([], "")
    if not paths and evaluation is None:
        print(f"acevis view: {note}", file=sys.stderr)
        return 2
    if note:
        console.print(note)
    bbox = None
    if args.bbox:
        from acevis.commands.options import parse_bbox
        from acevis.config import ConfigError

        try:
            bbox = parse_bbox(args.bbox)
        except ConfigError as e:
            print(f"acevis view: {e}", file=sys.stderr)
            return 2
    episodes, failed = [], []
    for p in paths:
        try:
            what = f"running {args.policy} on the recorded session {p}" if is_bag(p) else f"loading {p}"
            with console.status(f"{what} ..."):
                ep = open_path(p, bbox, args.policy, allow_truncated=args.allow_truncated)
        except RecordingError as e:
            msg = str(e).replace("Pass allow_truncated=True to use them", "Pass --allow-truncated to use them")
            print(f"acevis view: {msg}".replace("(mcap recover)", "(acevis recover PATH)"), file=sys.stderr)
            failed.append((str(p), e.reason))  # named on the page too
            continue
        if args.allow_truncated and is_bag(p):
            from acevis.bag.writer import BagTopics
            from acevis.record.recover import damage_notes

            for n in damage_notes(p, BagTopics().depth_topic):
                print(f"acevis view: warning: {n}", file=sys.stderr, flush=True)
        episodes.append(ep)
        extra = f" ({ep.problem})" if ep.problem else ""
        console.print(f"loaded {ep.label}: {ep.n_steps} steps{extra}")
    if not episodes and evaluation is None:
        return 2

    from acevis.viewer.app import ViewerApp
    from acevis.viewer.scoring import InformationGainScorer, ViewScorer, default_scorers

    scorers: list[ViewScorer]
    if args.no_model:
        scorers, notes = [InformationGainScorer()], ["ace-nbv: not loaded (--no-model)"]
    else:
        with console.status("loading the ACE-NBV model ..."):
            scorers, notes = default_scorers(args.checkpoint, args.device)
    for n in notes:
        console.print(f"[yellow]note[/yellow]: {n}")
    app = ViewerApp(episodes, host=args.host, port=args.port, scorers=scorers, notes=notes, token=token,
                    evaluation=evaluation, eval_factories={"trusted_source": args.source} if args.source else None,
                    problems=failed, shared=args.shared)
    moved = f" (port {args.port} was taken)" if app.server.get_port() != args.port and args.port != 0 else ""
    print(f"acevis viewer at {app.url}{moved}: open it in a browser; Ctrl-C to quit", flush=True)
    if app.network_urls or not is_loopback(args.host):
        reach = ", ".join(app.network_urls) or args.host
        port = app.server.get_port()
        made = "a token made for this start" if args.token is None else "the --token given"
        print(f"acevis view: warning: --host {args.host} serves the app, including the CPU-heavy 'imagine', to the "
              f"network at {reach}; requests without {made} are refused. The token crosses the network in clear "
              f"text (plain HTTP): beyond a trusted network use an SSH tunnel instead (ssh -L {port}:127.0.0.1:{port} "
              "HOST, and --host 127.0.0.1)", file=sys.stderr, flush=True)
    import signal

    # Ctrl-C / SIGINT quits even when this process started with SIGINT ignored (a background job of
    # a non-interactive shell inherits that, and Python then never raises KeyboardInterrupt)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        app.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        app.close()
    return 0
