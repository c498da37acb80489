"""Algorithm 1 planning and executing in Box2D, the paper's engine, instead of MuJoCo; README.md gives the
answer."""

CONFIGS = ("study_box2d",)
