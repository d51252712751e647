"""The episodes the viewer shows: loaded from recordings, or filled live by a running loop.

A :class:`ViewerEpisode` holds the same objects the loop hands its sinks (``EpisodeStart``,
``StepRecord`` list, ``EpisodeEnd``), so a replayed recording and a live run look identical to
the rest of the app. :func:`load_recording` opens a file and raises :class:`RecordingError`
naming the file and the reason when it cannot.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from acevis.core.records import EpisodeEnd, EpisodeStart, StepRecord
from acevis.viewer.status import episode_label

__all__ = ["RecordingError", "ViewerEpisode", "episode_label", "load_bag", "load_recording", "open_path"]

MCAP_MAGIC = b"\x89MCAP0\r\n"
"""First 8 bytes of every MCAP file."""


class RecordingError(RuntimeError):
    """A file the viewer cannot show; the message names the file and why."""

    def __init__(self, path: str | Path, reason: str) -> None:
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"cannot open {self.path}: {reason}")


@dataclass
class ViewerEpisode:
    """One episode on screen: ``start`` (None until a live run starts), ``steps`` in order,
    ``end`` (None while running or when the recording was cut short). ``label`` names it in the
    recording dropdown; ``path`` is the file it came from (None when live); ``problem`` says what
    is wrong with it, if anything (e.g. a truncated file). ``version`` increases whenever a live
    episode changes."""

    label: str
    start: EpisodeStart | None
    steps: list[StepRecord] = field(default_factory=list)
    end: EpisodeEnd | None = None
    path: Path | None = None
    live: bool = False
    problem: str = ""
    version: int = 0
    lock: threading.RLock = field(default_factory=threading.RLock, repr=False, compare=False)

    @property
    def n_steps(self) -> int:
        return len(self.steps)

    @property
    def key(self) -> str:
        """Identifies the episode in caches (episode id, else the label)."""
        return self.start.episode_id if self.start is not None else self.label

    def step(self, i: int) -> StepRecord:
        """Step ``i`` (clamped into range); raises IndexError when there are no steps yet."""
        if not self.steps:
            raise IndexError(f"episode {self.label!r} has no steps yet")
        return self.steps[max(0, min(int(i), len(self.steps) - 1))]


def sniff(path: Path) -> str:
    """What kind of file ``path`` is, from its MCAP header alone (works on truncated files):
    ``"ros2-bag"`` (profile ``ros2``: a recorded session) or ``"mcap"`` (anything else, e.g. an
    episode written by acevis).

    Raises :class:`RecordingError` for missing files, folders and files that are not MCAP.
    """
    if not path.exists():
        raise RecordingError(path, "no such file")
    if path.is_dir():
        if (path / "episode.mcap").is_file():
            return "episode-folder"
        mcaps = sorted(path.glob("*.mcap"))
        hint = f" (it holds {', '.join(p.name for p in mcaps[:3])}: pass one of those)" if mcaps else ""
        raise RecordingError(path, f"it is a folder without an episode.mcap{hint}")
    try:
        with path.open("rb") as f:
            head = f.read(4096)
    except OSError as e:
        raise RecordingError(path, f"it cannot be read ({e.strerror or e})") from e
    if not head.startswith(MCAP_MAGIC):
        what = "it is empty" if not head else "it is not an MCAP file (wrong magic bytes)"
        if path.suffix == ".rrd":
            what += "; .rrd files open in the Rerun viewer (`rerun FILE`): pass the episode's .mcap here"
        raise RecordingError(path, what)
    try:
        import io

        from mcap import records as R
        from mcap.stream_reader import StreamReader

        for rec in StreamReader(io.BytesIO(head), skip_magic=False, emit_chunks=False).records:
            if isinstance(rec, R.Header):
                return "ros2-bag" if rec.profile == "ros2" else "mcap"
            break
    except Exception:  # a header cut short: let the episode reader say what is wrong
        pass
    return "mcap"


def load_recording(path: str | Path) -> ViewerEpisode:
    """Open an acevis episode recording (``.mcap``, or a run folder holding ``episode.mcap``).

    Raises :class:`RecordingError` naming the file and the reason (missing, not MCAP, not an
    acevis episode, a ROS 2 bag that must be run through the engine first, no steps). A file left
    by a killed run opens with the steps it holds; ``problem`` then says so.
    """
    p = Path(path)
    kind = sniff(p)
    if kind == "episode-folder":
        p = p / "episode.mcap"
        kind = sniff(p)
    if kind == "ros2-bag":
        raise RecordingError(
            p, "it is a recorded session (ROS 2 bag), not an acevis episode: replay it with load_bag() "
            "or open_path() (what `acevis view` does), or run "
            f"`acevis run --source bag:{p} --bbox x0,y0,z0,x1,y1,z1` and open the episode.mcap it writes")
    from acevis.record.mcap_reader import read_episode

    try:
        ep = read_episode(p)
    except RecordingError:
        raise
    except Exception as e:
        msg = str(e)
        prefix = f"{p}: "
        reason = msg[len(prefix):] if msg.startswith(prefix) else f"{type(e).__name__}: {msg}"
        damage = _damage(p)
        if damage is not None:  # e.g. cut before its first record: say so rather than "not an episode"
            reason = damage_text(damage, p, f"nothing of it can be shown ({reason})")
        raise RecordingError(p, reason) from e
    steps = list(ep.steps)
    if not steps:
        if ep.corrupt or ep.truncated:
            raise RecordingError(p, damage_text(ep, p, "before its first complete step"))
        raise RecordingError(p, "the episode has no steps (was the run killed before its first view?)")
    problem = ""
    if ep.corrupt or ep.truncated:
        n = len(steps)
        problem = damage_text(ep, p, f"showing the {n} step{'s' if n != 1 else ''} before the damage")
    return ViewerEpisode(episode_label(ep.start, p), ep.start, steps, ep.end, path=p,
                         problem=problem)


def _damage(path: Path) -> Any:
    """The reader's scan of ``path`` when the file is damaged (truncated or corrupt), else None."""
    try:
        from acevis.record.mcap_reader import scan_mcap

        scan = scan_mcap(path, set())
    except Exception:
        return None
    return scan if scan.truncated or scan.corrupt else None


def damage_text(ep: Any, path: Path, what: str) -> str:
    """What is wrong with a damaged episode file ``ep`` (the reader's
    :class:`~acevis.record.mcap_reader.Episode` or scan: ``corrupt``, ``problem``) and what to do: ``"the recording is corrupt (CRC validation failed near byte N ...): <what>;
    `acevis recover PATH` writes a readable copy of every record before the damage"``."""
    kind = "corrupt" if ep.corrupt else "incomplete"
    reason = ep.problem or "the file ends without a footer"
    return (f"the recording is {kind} ({reason}): {what}; `acevis recover {path}` writes a readable copy of "
            "every record before the damage")


def load_bag(path: str | Path, bbox: Any = None, policy: str = "breyer-ig", seed: int = 0,
             on_step: Callable[[Any], None] | None = None, allow_truncated: bool = False) -> ViewerEpisode:
    """Replay a recorded session (ROS 2 bag in MCAP, or a rosbag2 folder): run the closed loop on
    its recorded frames with ``policy`` (the candidate views are the recorded views) and show the
    episode that results. ``bbox`` is the target (:class:`~acevis.core.geometry.Bbox`, base
    frame); None takes it from the bag's acevis metadata. No grasp is executed (the outcome is
    unknown unless the bag records one). ``allow_truncated``: replay the frames before the damage
    of a truncated or corrupt bag instead of refusing it.
    """
    p = Path(path)
    if not p.exists():
        raise RecordingError(p, "no such file or folder")
    from acevis.core.loop import LoopConfig, run_episode
    from acevis.core.policies import make_policy
    from acevis.core.protocols import ListSink
    from acevis.sources import BagOptions, parse_source

    try:
        spec = parse_source(f"bag:{p}", ("bag",))
        source = spec.factory(BagOptions(target_bbox=bbox, allow_truncated=allow_truncated))()
    except Exception as e:
        msg = str(e)
        raise RecordingError(p, msg[len(f"{p}: "):] if msg.startswith(f"{p}: ") else f"{type(e).__name__}: {msg}") from e
    sink = ListSink()
    try:
        run_episode(source, make_policy(policy), seed, sink, LoopConfig(execute=True),
                    run_config={"command": "view --bag", "policy": policy, "source": spec.text}, on_step=on_step)
    except Exception as e:
        raise RecordingError(p, f"the engine failed on this session ({type(e).__name__}: {e})") from e
    finally:
        source.close()
    start = sink.starts[0]
    return ViewerEpisode(f"{p.stem} · {policy} on the recorded session", start, sink.steps,
                         sink.ends[0] if sink.ends else None, path=p)


def is_bag(path: str | Path) -> bool:
    """Whether ``path`` is a recorded session: a ROS 2 bag in MCAP or a rosbag2 folder."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file() and not (p / "episode.mcap").is_file()
    try:
        return sniff(p) == "ros2-bag"
    except RecordingError:
        return False


def open_path(path: str | Path, bbox: Any = None, policy: str = "breyer-ig",
              allow_truncated: bool = False) -> ViewerEpisode:
    """An episode recording (:func:`load_recording`) or a recorded session (:func:`load_bag`,
    with ``bbox``, ``policy`` and ``allow_truncated``), whichever ``path`` is."""
    if is_bag(path):
        return load_bag(path, bbox, policy, allow_truncated=allow_truncated)
    return load_recording(path)


def sample_recordings(root: Path | None = None) -> list[Path]:
    """The sample recordings that ship with acevis: ``recordings/*/episode.mcap`` and
    ``recordings/*.mcap`` next to the package (or under the current directory), episodes first,
    each group sorted by name. Recorded sessions (ROS 2 bags) are included; see :func:`is_bag`."""
    here = Path(__file__).resolve().parents[2]
    roots = [root] if root is not None else [here / "recordings", Path.cwd() / "recordings"]
    seen: dict[Path, None] = {}
    for r in roots:
        if r.is_dir():
            for f in [*sorted(r.glob("*/episode.mcap")), *sorted(r.glob("*.mcap"))]:
                seen.setdefault(f.resolve(), None)
    return list(seen)
