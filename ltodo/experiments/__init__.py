"""Experiments over whole episodes, scored by ground truth the policy never sees."""
