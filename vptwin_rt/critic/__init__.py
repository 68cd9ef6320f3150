"""The matched critic experiment: the same candidate plans before every critic, at a chosen sim-to-real gap.

`protocol` fixes the val and test trials, `pool` builds and judges each trial's candidates and runs them in the
proxy-real world, `choose` sets the thresholds on val, `report` writes the tables, the CSV and the plot
(docs/critic.md).
"""
