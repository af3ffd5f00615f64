"""The catch-and-throw task: factor names, the contact-frame rule, the ball's path and hand points, contact correction.

The only layer that knows about balls; the generic stages (io, motion, model, generation) never import it.
"""
