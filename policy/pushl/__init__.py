"""Push-L: the task (task: walls, goals, scoring, layouts, resets; no physics engine), the
pymunk simulation (env), drawing and video (render), the policy interface (policy), the
scripted expert, demonstrations, evaluation (evaluate; jittered copies of fixed starts: jitter;
the paired test of two policies on the same episodes: paired)."""
