"""Running a campaign: the plan (`plan`), the loop that trains a job's seeds (`loop`), the worker that runs a
job with checkpoints (`worker`, `checkpoint`), the events it reports (`events`), the executors that place
jobs (`executors`), and the driver that alone writes the store (`driver`). Only `loop` and the worker's job
import torch; the driver side is torch-free."""
