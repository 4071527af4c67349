"""The paper's numbers, transcribed from ``vla-cf-paper.tex`` (percentages as printed).

Every constant names the table (LaTeX label) and rows it comes from. Only simulation results
are transcribed; the real-world breakdown (Tab. VIII, ``tab:realworld``) is used for its format
(``metrics.tables.confusion_tables``), its scenes have no counterpart here.

Our heads vs the paper's models: the L1 head regresses action chunks with an L1 loss, like
OpenVLA-OFT; the flow head is a flow-matching action expert, like pi0 / pi0.5. Each table of
the report shows, beside our head, the paper model of the same action head
(``MODEL_FOR_HEAD``); Tab. IV exists only for pi0.5 and is compared with both heads.
"""

from __future__ import annotations

from types import MappingProxyType

MODELS = ("OpenVLA-OFT", "pi0", "pi0.5")
MODEL_FOR_HEAD = MappingProxyType({"l1": "OpenVLA-OFT", "flow": "pi0.5"})
MODEL_LABEL = MappingProxyType({"OpenVLA-OFT": "OpenVLA-OFT", "pi0": "π0", "pi0.5": "π0.5"})

# Our guidance variant names for the paper's rows.
TAB1_ROWS = MappingProxyType({"none": "V+L", "vision_only": "V", "language_only": "L"})
TAB4_ROWS = MappingProxyType(
    {"none": "R1", "dropout": "R2", "tf": "R3", "va_lora": "R4", "va": "R5"}
)

TAB1_SOURCE = "Tab. I (tab:libero): LIBERO in-domain success, modality ablation (V, L)"
# model -> row (our guidance name) -> suite -> success %; "average" is the paper's Avg. column
TAB1 = {
    "OpenVLA-OFT": {
        "none": {"libero_spatial": 97.6, "libero_object": 98.4, "libero_goal": 97.9, "libero_10": 94.5, "average": 97.1},
        "vision_only": {"libero_spatial": 83.2, "libero_object": 98.2, "libero_goal": 10.0, "libero_10": 85.0, "average": 69.1},
        "language_only": {"libero_spatial": 0.0, "libero_object": 0.0, "libero_goal": 3.4, "libero_10": 0.0, "average": 0.9},
    },
    "pi0": {
        "none": {"libero_spatial": 96.8, "libero_object": 98.8, "libero_goal": 95.8, "libero_10": 85.2, "average": 94.2},
        "vision_only": {"libero_spatial": 28.0, "libero_object": 26.8, "libero_goal": 3.4, "libero_10": 15.6, "average": 18.5},
        "language_only": {"libero_spatial": 0.0, "libero_object": 0.0, "libero_goal": 2.2, "libero_10": 0.0, "average": 0.6},
    },
    "pi0.5": {
        "none": {"libero_spatial": 98.8, "libero_object": 98.2, "libero_goal": 98.0, "libero_10": 92.4, "average": 96.9},
        "vision_only": {"libero_spatial": 68.2, "libero_object": 56.6, "libero_goal": 10.2, "libero_10": 71.6, "average": 51.7},
        "language_only": {"libero_spatial": 0.0, "libero_object": 0.0, "libero_goal": 0.0, "libero_10": 0.0, "average": 0.0},
    },
}  # fmt: skip

TAB2_SOURCE = "Tab. II (tab:training_task_objects): CF-Spatial vs CF-Focused, no guidance"
# model (or "Avg.") -> metric -> suite -> faithful %
TAB2 = {
    "OpenVLA-OFT": {
        "grounding": {"libero_cf_spatial": 6.8, "libero_cf_spatial_focused": 31.9},
        "success": {"libero_cf_spatial": 1.1, "libero_cf_spatial_focused": 14.4},
    },
    "pi0": {
        "grounding": {"libero_cf_spatial": 70.9, "libero_cf_spatial_focused": 92.7},
        "success": {"libero_cf_spatial": 34.4, "libero_cf_spatial_focused": 51.1},
    },
    "pi0.5": {
        "grounding": {"libero_cf_spatial": 39.3, "libero_cf_spatial_focused": 68.5},
        "success": {"libero_cf_spatial": 24.4, "libero_cf_spatial_focused": 54.4},
    },
    "Avg.": {
        "grounding": {"libero_cf_spatial": 39.0, "libero_cf_spatial_focused": 64.4},
        "success": {"libero_cf_spatial": 20.0, "libero_cf_spatial_focused": 40.0},
    },
}

TAB3_SOURCE = "Tab. III (tab:libero_cf): LIBERO-CF, rows / (none), TF, VA"
# model -> metric -> row (our guidance name) -> suite -> (faithful %, biased %)
TAB3 = {
    "OpenVLA-OFT": {
        "grounding": {
            "none": {"libero_cf_spatial": (6.8, 84.7), "libero_cf_object": (2.0, 99.6), "libero_cf_long": (4.0, 62.9), "libero_cf_ood": (6.0, 87.3), "average": (4.7, 83.6)},
            "tf": {"libero_cf_spatial": (11.1, 78.5), "libero_cf_object": (1.6, 100.0), "libero_cf_long": (4.9, 61.1), "libero_cf_ood": (5.6, 88.1), "average": (5.8, 81.9)},
            "va": {"libero_cf_spatial": (26.5, 59.5), "libero_cf_object": (3.8, 91.8), "libero_cf_long": (6.9, 60.0), "libero_cf_ood": (7.9, 50.1), "average": (11.3, 65.4)},
        },
        "success": {
            "none": {"libero_cf_spatial": (1.1, 80.7), "libero_cf_object": (0.0, 97.6), "libero_cf_long": (0.2, 54.4), "libero_cf_ood": (0.1, 81.7), "average": (0.4, 78.6)},
            "tf": {"libero_cf_spatial": (3.3, 73.3), "libero_cf_object": (0.0, 94.4), "libero_cf_long": (0.2, 54.0), "libero_cf_ood": (0.1, 83.5), "average": (0.9, 76.3)},
            "va": {"libero_cf_spatial": (7.9, 35.2), "libero_cf_object": (0.0, 57.0), "libero_cf_long": (0.4, 48.9), "libero_cf_ood": (0.1, 22.7), "average": (2.1, 41.0)},
        },
    },
    "pi0": {
        "grounding": {
            "none": {"libero_cf_spatial": (70.9, 37.1), "libero_cf_object": (6.0, 59.4), "libero_cf_long": (20.4, 83.1), "libero_cf_ood": (18.0, 72.4), "average": (28.8, 63.0)},
            "tf": {"libero_cf_spatial": (74.5, 32.5), "libero_cf_object": (12.2, 50.6), "libero_cf_long": (19.6, 81.8), "libero_cf_ood": (21.1, 72.4), "average": (31.9, 59.3)},
            "va": {"libero_cf_spatial": (85.2, 24.4), "libero_cf_object": (13.8, 53.8), "libero_cf_long": (22.7, 82.2), "libero_cf_ood": (27.6, 47.5), "average": (37.3, 52.0)},
        },
        "success": {
            "none": {"libero_cf_spatial": (34.4, 19.1), "libero_cf_object": (0.0, 45.0), "libero_cf_long": (1.1, 63.1), "libero_cf_ood": (2.7, 52.9), "average": (9.6, 45.0)},
            "tf": {"libero_cf_spatial": (33.5, 14.4), "libero_cf_object": (0.6, 15.0), "libero_cf_long": (2.0, 38.7), "libero_cf_ood": (2.1, 42.3), "average": (9.6, 27.6)},
            "va": {"libero_cf_spatial": (36.7, 6.1), "libero_cf_object": (0.0, 29.2), "libero_cf_long": (2.9, 48.7), "libero_cf_ood": (2.1, 19.2), "average": (10.4, 25.8)},
        },
    },
    "pi0.5": {
        "grounding": {
            "none": {"libero_cf_spatial": (39.3, 61.3), "libero_cf_object": (11.4, 68.8), "libero_cf_long": (51.6, 58.4), "libero_cf_ood": (20.7, 74.0), "average": (30.8, 65.6)},
            "tf": {"libero_cf_spatial": (52.0, 45.3), "libero_cf_object": (24.6, 65.2), "libero_cf_long": (60.7, 56.7), "libero_cf_ood": (24.8, 71.9), "average": (40.5, 59.8)},
            "va": {"libero_cf_spatial": (50.7, 45.2), "libero_cf_object": (34.0, 49.8), "libero_cf_long": (64.2, 61.1), "libero_cf_ood": (36.4, 52.8), "average": (46.3, 52.2)},
        },
        "success": {
            "none": {"libero_cf_spatial": (24.4, 56.9), "libero_cf_object": (5.8, 66.8), "libero_cf_long": (15.8, 50.4), "libero_cf_ood": (6.9, 69.6), "average": (13.2, 60.9)},
            "tf": {"libero_cf_spatial": (27.3, 33.3), "libero_cf_object": (9.2, 41.4), "libero_cf_long": (20.9, 36.7), "libero_cf_ood": (9.9, 62.7), "average": (16.8, 43.5)},
            "va": {"libero_cf_spatial": (31.6, 36.0), "libero_cf_object": (18.0, 29.8), "libero_cf_long": (26.7, 41.8), "libero_cf_ood": (10.3, 37.1), "average": (21.7, 36.2)},
        },
    },
}  # fmt: skip

TAB4_SOURCE = "Tab. IV (tab:training_strategies): CAG training strategies R1-R5, pi0.5"
TAB4_MODEL = "pi0.5"
# metric -> row (our guidance name) -> suite -> (faithful %, biased %)
TAB4 = {
    "grounding": {
        "none": {"libero_cf_spatial": (39.3, 61.3), "libero_cf_long": (51.6, 58.4)},
        "dropout": {"libero_cf_spatial": (9.5, 89.3), "libero_cf_long": (34.0, 83.1)},
        "tf": {"libero_cf_spatial": (52.0, 45.3), "libero_cf_long": (60.7, 56.7)},
        "va_lora": {"libero_cf_spatial": (52.3, 47.5), "libero_cf_long": (64.9, 59.6)},
        "va": {"libero_cf_spatial": (50.7, 45.2), "libero_cf_long": (64.2, 61.1)},
    },
    "success": {
        "none": {"libero_cf_spatial": (24.4, 56.9), "libero_cf_long": (15.8, 50.4)},
        "dropout": {"libero_cf_spatial": (3.7, 86.5), "libero_cf_long": (2.7, 71.3)},
        "tf": {"libero_cf_spatial": (27.3, 33.3), "libero_cf_long": (20.9, 36.7)},
        "va_lora": {"libero_cf_spatial": (27.7, 37.1), "libero_cf_long": (26.4, 41.6)},
        "va": {"libero_cf_spatial": (31.6, 36.0), "libero_cf_long": (26.7, 41.8)},
    },
}

GUIDANCE_SCALE_SOURCE = (
    "Sec. V-C 'Guidance Scales' (fig:guidance_scale) and App. B implementation details"
)
# the omega the paper uses per model ("to achieve the best manipulation performance")
GUIDANCE_SCALE = {"OpenVLA-OFT": 3.0, "pi0": 1.5, "pi0.5": 1.5, "X-VLA": 1.5}

FIG2A_SOURCE = "Fig. 2a (fig:vision_shortcut a): grasp heatmaps, 50 trials, pi0.5, CF-Spatial"
FIG4_SOURCE = "Fig. 4 (fig:guidance_scale): grounding and success vs omega, pi0.5 and OpenVLA-OFT"
TAB8_SOURCE = "Tab. VIII (tab:realworld): instructed vs executed breakdown (real world)"
PRESERVATION_SOURCE = "Sec. VI-C Summary: improvements come without loss on the training tasks"


def model_for_head(head: str) -> str:
    """The paper model with the same kind of action head as our ``head``."""
    return MODEL_FOR_HEAD.get(head, "pi0.5")
