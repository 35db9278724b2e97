"""Gate efficacy: does the gate file reject what it should, and only that? (issue 9)

``perturb`` holds the perturbations of a policy applied at inference and the fixed table of the
gate each is meant to trip; ``run`` runs the whole gate file on the clean checkpoint and on each
perturbation and writes the table (``table`` renders it).
"""
