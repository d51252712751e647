"""Which recordings ``acevis view`` opens when given paths, or none (the bundled sample)."""

from __future__ import annotations

from pathlib import Path


def resolve_paths(paths: list[str]) -> tuple[list[Path], str]:
    """The files to open and a note about where they came from ("" when given)."""
    if paths:
        return [Path(p) for p in paths], ""
    from acevis.viewer import episodes

    found = episodes.sample_recordings()
    samples = [p for p in found if not episodes.is_bag(p)]
    if not samples:
        return [], ("no PATH given and no sample episode is bundled (recordings/ holds no acevis episode"
                    + (f"; it has the recorded session {found[0]}: `acevis view {found[0]}` replays it" if found else "")
                    + "): pass a recording, e.g. `acevis view out/ep0/episode.mcap` "
                    "(write one with `acevis run --out out/ep0`)")
    bags = [p for p in found if episodes.is_bag(p)]
    more = f" (the recorded session: `acevis view {bags[0]}`)" if bags else ""
    return samples[:1], f"no PATH given: opening the sample recording {samples[0]}{more}"


__all__ = ["resolve_paths"]
