"""The closed loop: cameras -> perception -> sim-frame observation -> policy -> world -> base -> IK -> robot.

One control step of :class:`s2r.loop.runner.ClosedLoop` is capture -> observe
(:mod:`~s2r.loop.observation`) -> plan (:mod:`~s2r.loop.plan`) -> command and send
(:mod:`~s2r.loop.command`) -> score. The synthetic table: :mod:`~s2r.loop.session`,
:mod:`~s2r.loop.synthetic`; the real table or a recording: :mod:`~s2r.loop.real`,
:mod:`~s2r.loop.cameras`. Scripted perturbations (the paper's four, ``s2r run --perturb``):
:mod:`~s2r.loop.perturbation`.
"""
