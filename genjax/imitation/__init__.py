"""Imitation learning: multitask DAgger distillation of PPO experts into visuomotor students."""

from genjax.imitation.buffer import TrajectoryBuffer, epoch_permutation, gather, init_buffer, insert
from genjax.imitation.dagger import (
    Dagger,
    DaggerConfig,
    DaggerResult,
    Student,
    TeacherGroup,
    export_student,
    load_student,
    load_teacher,
    make_student,
    teacher_dirs,
    train,
)

__all__ = [
    "Dagger",
    "DaggerConfig",
    "DaggerResult",
    "Student",
    "TeacherGroup",
    "TrajectoryBuffer",
    "epoch_permutation",
    "export_student",
    "gather",
    "init_buffer",
    "insert",
    "load_student",
    "load_teacher",
    "make_student",
    "teacher_dirs",
    "train",
]
