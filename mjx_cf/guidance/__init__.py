"""Counterfactual Action Guidance: one fused two-branch call, schedules, flow mixing."""

from mjx_cf.guidance.cag import (
    FLOW_MODES,
    GUIDANCE_VARIANTS,
    HEADS,
    PRIOR_VARIANTS,
    SAME_PARAMS_VARIANTS,
    SINGLE_BRANCH_VARIANTS,
    GuidanceConfig,
    blind_observation,
    cag_mix,
    check_variant,
    guidance_params,
    make_guided_apply,
    make_guided_policy,
    null_tokens_like,
    stack_params,
)
from mjx_cf.guidance.schedules import (
    FLOW_TIME_SCHEDULES,
    SCHEDULES,
    ScheduleParams,
    check_schedule,
    schedule_omega,
)

__all__ = [
    "FLOW_MODES",
    "FLOW_TIME_SCHEDULES",
    "GUIDANCE_VARIANTS",
    "HEADS",
    "PRIOR_VARIANTS",
    "SAME_PARAMS_VARIANTS",
    "SCHEDULES",
    "SINGLE_BRANCH_VARIANTS",
    "GuidanceConfig",
    "ScheduleParams",
    "blind_observation",
    "cag_mix",
    "check_schedule",
    "check_variant",
    "guidance_params",
    "make_guided_apply",
    "make_guided_policy",
    "null_tokens_like",
    "schedule_omega",
    "stack_params",
]
