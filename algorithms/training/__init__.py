"""Fine-tuning on a user's own data (issue 15): the truth from a municipal
reference, a spatial hold-out of whole blocks, training tiles cut through the
mapping pipeline's own steps, and the before/after report. No torch here: the
training loops live in models/."""
