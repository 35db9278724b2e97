"""Runs where teams look: a verified gate run or ladder run as MLflow runs or an offline W&B run.

:mod:`.record` is the tracker-neutral value (and the key and value rules both trackers share),
:mod:`.sources` builds it from verified evidence only, :mod:`.mlflow_store` and
:mod:`.wandb_run` write it, each importing its tracker (the optional extras ``ilgate[mlflow]`` and
``ilgate[wandb]``) only inside the function that writes.
"""
