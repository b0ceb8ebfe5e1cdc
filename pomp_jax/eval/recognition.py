"""Are the labels the controls ask for recognised in the generated motion? (The paper's "#styles" of Table 1;
issue 22's style and content targets.)

Every evaluated character is rerun with one label of the dataset's vocabulary forced on every frame
(``EvalConfig.style`` / ``EvalConfig.content``: the style one-hot, or the content one-hot that ``pomp demo
--action`` sets), and the FMD encoder's classifier head for that label set (``eval.fmd_encoder``: 1 s windows of
root-frame joint positions and velocities, trained on the mocap) labels the generated windows after the warm-up.
Per label: the share of windows classified as that label (accuracy); a label counts as reproduced when it is the
most frequent prediction.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import replace

import numpy as np

from pomp_jax.errors import PompInputError

HEADS = ("content", "style")          # the FMD encoder's label sets, in its heads' order


def label_recognition(checkpoint, ds, cfg, scorer, generator, what: str = "style", labels: list[str] | None = None,
                      log=print) -> dict:
    """{"reproduced": "k/n", "labels": [...], "per_label_accuracy": {label: share}, "windows": {label: N}} for
    ``what`` ("style" or "content"), over ``labels`` (default: every label of the dataset's vocabulary that the
    model has a control slot for). ``checkpoint``, ``ds``, ``cfg`` (``EvalConfig``), ``scorer``
    (``scoring.load_fmd_scorer``) and ``generator`` as ``scoring.evaluate`` takes them."""
    from pomp_jax.eval.scoring import evaluate

    if what not in HEADS:
        raise PompInputError(f"what={what!r}; expected one of {HEADS}", field="what")
    if len(scorer.cfg.heads) <= HEADS.index(what):
        raise PompInputError(f"the FMD encoder {scorer.path} has no {what} head", path=scorer.path, field="heads")
    vocab = list(ds.vocab.get(what, []))
    slots = generator.models.config.layout.n_gait if what == "content" else generator.models.config.layout.n_style
    wanted = vocab[:slots] if labels is None else list(labels)
    unknown = [w for w in wanted if w not in vocab[:slots]]
    if unknown:
        raise PompInputError(f"{what} labels {unknown} are not among the model's {vocab[:slots]}", field=what)
    per, count, ok = {}, {}, []
    for label in wanted:
        k = vocab.index(label)
        r = evaluate(checkpoint, ds, replace(cfg, **{what: k}), scorer=scorer, generator=generator,
                     log=lambda *_: None)
        win = r.get("_windows")
        if win is None or len(win) == 0:
            continue
        pred = scorer.predict_style(win)[:, HEADS.index(what)]
        per[label], count[label] = float(np.mean(pred == k)), len(pred)
        if Counter(pred.tolist()).most_common(1)[0][0] == k:
            ok.append(label)
        log(f"  {what} {label}: {100 * per[label]:.0f} % of {count[label]} windows")
    return {"reproduced": f"{len(ok)}/{len(per)}", "labels": ok, "per_label_accuracy": per, "windows": count}


__all__ = ["HEADS", "label_recognition"]
