"""Are the labels the controls ask for recognised in the generated motion? (The paper's "#styles" of Table 1;
issue 22's style and content targets.)

The FMD encoder's classifier head for the label set (``eval.fmd_encoder``: 1 s windows of root-frame joint
positions and velocities, trained on the mocap) labels the generated windows after the warm-up, and each is
compared with the label the controls asked for at the window's start:

- styles are forced: every evaluated character is rerun with one style on every frame (``EvalConfig.style``);
- contents are asked for on the clips that have them: one run with every clip's own controls (its path, speed
  and content one-hot, which is what ``pomp demo --action`` sets), the windows grouped by the content asked for.
  Forcing a content onto another clip's path would ask for a walk at a run's speed (``force=True`` does it).

Per label: the share of its windows classified as that label (accuracy); a label counts as reproduced when it
is the most frequent prediction.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import replace

import numpy as np

from pomp_jax.errors import PompInputError

HEADS = ("content", "style")          # the FMD encoder's label sets, in its heads' order


def label_recognition(checkpoint, ds, cfg, scorer, generator, what: str = "style", labels: list[str] | None = None,
                      force: bool | None = None, log=print) -> dict:
    """{"reproduced": "k/n", "labels": [...], "per_label_accuracy": {label: share}, "windows": {label: N},
    "confusion": {label asked for: {label predicted: windows}}, "forced": bool} for ``what`` ("style" or
    "content") over ``labels`` (default: every label of the dataset's vocabulary that the model has a control
    slot for; with ``force`` False only those some clip asks for).
    ``force`` (default: True for styles, False for contents; module doc). ``checkpoint``, ``ds``, ``cfg``
    (``EvalConfig``), ``scorer`` (``scoring.load_fmd_scorer``) and ``generator`` as ``scoring.evaluate`` takes
    them."""
    from pomp_jax.eval.scoring import evaluate

    if what not in HEADS:
        raise PompInputError(f"what={what!r}; expected one of {HEADS}", field="what")
    if len(scorer.cfg.heads) <= HEADS.index(what):
        raise PompInputError(f"the FMD encoder {scorer.path} has no {what} head", path=scorer.path, field="heads")
    force = (what == "style") if force is None else bool(force)
    if what == "style" and not force:
        raise PompInputError("styles are recognised with force=True (the clips' own styles: Table 1's rows)",
                             field="force")
    vocab = list(ds.vocab.get(what, []))
    slots = generator.models.config.layout.n_gait if what == "content" else generator.models.config.layout.n_style
    wanted = vocab[:slots] if labels is None else list(labels)
    unknown = [w for w in wanted if w not in vocab[:slots]]
    if unknown:
        raise PompInputError(f"{what} labels {unknown} are not among the model's {vocab[:slots]}", field=what)
    head = HEADS.index(what)
    runs = {}                                               # label index -> the head's predictions of its windows
    if force:
        for label in wanted:
            k = vocab.index(label)
            r = evaluate(checkpoint, ds, replace(cfg, **{what: k}), scorer=scorer, generator=generator,
                         log=lambda *_: None)
            win = r.get("_windows")
            if win is not None and len(win):
                runs[k] = scorer.predict_style(win)[:, head]
    else:
        r = evaluate(checkpoint, ds, cfg, scorer=scorer, generator=generator, log=lambda *_: None)
        win, asked = r.get("_windows"), r.get("_window_content")
        if win is not None and len(win):
            pred = scorer.predict_style(win)[:, head]
            for label in wanted:
                k = vocab.index(label)
                if np.any(asked == k):
                    runs[k] = pred[asked == k]
    per, count, ok, confusion = {}, {}, [], {}
    for k, pred in runs.items():
        label = vocab[k]
        per[label], count[label] = float(np.mean(pred == k)), len(pred)
        ranked = Counter(pred.tolist()).most_common()
        confusion[label] = {(vocab[j] if 0 <= j < len(vocab) else str(j)): n for j, n in ranked}
        if ranked[0][0] == k:
            ok.append(label)
        log(f"  {what} {label}: {100 * per[label]:.0f} % of {count[label]} windows")
    return {"reproduced": f"{len(ok)}/{len(per)}", "labels": ok, "per_label_accuracy": per, "windows": count,
            "confusion": confusion, "forced": force}


__all__ = ["HEADS", "label_recognition"]
