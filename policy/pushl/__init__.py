"""Push-L: the task (task: walls, goals, scoring, layouts, resets; no physics engine), the
pymunk simulation (env), drawing and video (render), the policy interface (policy), the
scripted expert, demonstrations, evaluation."""
