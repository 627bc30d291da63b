"""The main job and the study as resumable stages (tools/demo.py, tools/study.py)."""
