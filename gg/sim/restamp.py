"""Restamp a data-engine folder (gg.sim.datagen) with the current simulator digest, on proof that its trials still hold.

    python -m gg.sim.restamp FOLDER [--golden tests/data/golden_trials.json] [--check]

A folder's manifest records `gg.provenance.simulator_digest()` of the code that simulated it, and
each chunk embeds `gg.sim.datagen.manifest_digest(manifest)`; `load_records` refuses a folder
whose digest is not the current code's. A refactor that changes the code but not the physics
changes the digest too. This command migrates such a folder only with proof:

(a) the folder's stored digest is one whose code reproduced the golden trials (gg.sim.golden):
    the digest that made them, or one in the golden file's "verified" list;
(b) the golden trials, rerun now, reproduce the golden results bit for bit.

Then it rewrites each chunk's embedded digest (every other array bit-identical, each chunk
written atomically) and the manifest's "simulator" field last, and adds the current digest to
the golden file's "verified" list (the proof (b) just made), so that a later refactor can
restamp from it. A folder whose digest is neither proven nor the current one is refused. It
is idempotent, and a run killed at any point (kill -9 included) leaves a folder that the next
run completes: chunks already carrying the new digest are skipped, and the manifest keeps the
old digest until every chunk is done.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from gg.io import write_bytes_atomic
from gg.sim import golden as golden_mod
from gg.types import GGError, exits_on_error


def _read_manifest(folder: Path) -> dict:
    path = folder / "manifest.json"
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise GGError(f"{folder} is not a readable data-engine folder ({path}: {e})") from None


def _chunk_arrays(path: Path) -> dict:
    """Every array of chunk `path`, in file order."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise GGError(f"dataset chunk {path} is corrupt ({type(e).__name__}: {e}); delete it and rerun "
                      "the engine to regenerate it, then restamp") from None


def _chunk_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # as gg.sim.datagen writes chunks: digest first, then the fields
    return buf.getvalue()


def restamp(folder: str | Path, *, golden_path: str | Path = golden_mod.GOLDEN_PATH, check_only: bool = False,
            log: Callable[[str], None] = print) -> dict:
    """Migrate `folder` to the current simulator digest (see the module docstring).

    Args:
        folder: a gg.sim.datagen folder (manifest.json, chunks/*.npz).
        golden_path: the golden-trials file; the folder's digest must be one it proves (a).
        check_only: verify (a) and (b) and count the chunks to rewrite, but write nothing.

    Returns:
        {"folder", "from", "to", "rewritten", "already", "manifest": "rewritten" | "already" | "unchanged"}.

    Raises:
        GGError: the folder's digest is neither proven by the golden file nor the current one, the
            golden trials do not reproduce, or a chunk is corrupt or from another manifest.
    """
    from gg.provenance import simulator_digest  # pylint: disable=import-outside-toplevel
    from gg.sim.datagen import FORMAT, manifest_digest  # pylint: disable=import-outside-toplevel

    folder = Path(folder)
    man = _read_manifest(folder)
    if man.get("format") != FORMAT:
        raise GGError(f"{folder}/manifest.json has format {man.get('format')!r}; restamp reads {FORMAT!r} folders")
    gold = golden_mod.load(golden_path)
    proven, now, stored = golden_mod.proven_digests(gold), simulator_digest(), man.get("simulator")
    if stored not in (*proven, now):
        raise GGError(f"{folder} was simulated with digest {stored}, which is neither one whose code reproduced the "
                      f"golden trials ({', '.join(proven)}) nor this code's ({now}): there is no proof its "
                      "verdicts hold; regenerate it")
    if stored == now:
        log(f"{folder}: manifest already at {now}; checking the chunks")
    olds = proven if stored == now else [stored]  # a run killed mid-way left chunks at the old digest
    old_digests = {manifest_digest(dict(man, simulator=d)) for d in olds}
    new_digest = manifest_digest(dict(man, simulator=now))
    chunks = sorted((folder / "chunks").glob("*.npz"))
    todo, already = [], 0
    for path in chunks:
        arrays = _chunk_arrays(path)
        d = str(arrays.get("digest", ""))
        if d == new_digest:
            already += 1
        elif d in old_digests:
            todo.append(path)
        else:
            raise GGError(f"dataset chunk {path} carries digest {d!r}, from neither this folder's manifest at "
                          f"{stored} nor at {now}; delete it and rerun the engine")
    out = {"folder": str(folder), "from": stored, "to": now, "rewritten": 0, "already": already,
           "to_rewrite": len(todo), "manifest": "already" if stored == now else "to rewrite"}
    if not todo and stored == now:
        log(f"{folder}: already at {now} ({already} chunks); nothing to restamp")
        return dict(out, manifest="unchanged" if already == 0 else "already")
    log(f"{folder}: rerunning the golden trials of {golden_path} (made by simulator {gold['simulator']})")
    bad = golden_mod.compare(gold, golden_mod.rerun(gold))
    if bad:
        raise GGError("the golden trials no longer reproduce with this code, so the physics changed and "
                      f"{folder}'s verdicts do not carry over; regenerate it. Differences: " + "; ".join(bad))
    log(f"{folder}: golden trials reproduce bit for bit; {len(todo)} chunks to restamp, {already} done")
    if check_only:
        return out
    for path in todo:
        arrays = _chunk_arrays(path)
        arrays["digest"] = np.array(new_digest)
        data = _chunk_bytes(arrays)
        with np.load(io.BytesIO(data), allow_pickle=False) as z:  # what goes to disk reads back identical
            if list(z.files) != list(arrays) or not all(
                    z[k].dtype == v.dtype and np.array_equal(z[k], v) for k, v in arrays.items()):
                raise GGError(f"restamping {path} would change its arrays; left as it was")
        write_bytes_atomic(path, data)
        out["rewritten"] += 1
    if stored != now:
        new_man = dict(man, simulator=now)
        write_bytes_atomic(folder / "manifest.json", (json.dumps(new_man, indent=1, sort_keys=True) + "\n").encode())
        out["manifest"] = "rewritten"
    from gg.rundir import git_commit  # pylint: disable=import-outside-toplevel

    golden_mod.record_proof(golden_path, gold, now, commit=git_commit(),
                            date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
    log(json.dumps(out))
    return out


@exits_on_error("restamp")
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m gg.sim.restamp", description=__doc__.splitlines()[0])
    p.add_argument("folder", help="a gg.sim.datagen folder (manifest.json, chunks/)")
    p.add_argument("--golden", default=str(golden_mod.GOLDEN_PATH), help="golden-trials file (default: %(default)s)")
    p.add_argument("--check", action="store_true", help="verify the proof and count chunks; write nothing")
    a = p.parse_args(argv)
    restamp(a.folder, golden_path=a.golden, check_only=a.check)
    return 0


if __name__ == "__main__":
    sys.exit(main())
