"""The walking task (paper Section III-E): episodes, observation, reward, termination, one control tick."""
