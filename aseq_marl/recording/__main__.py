"""``python -m aseq_marl.recording [STEPS]``: print :func:`bench_recording` as JSON."""

from aseq_marl.recording.bench import bench_recording

if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(bench_recording(int(sys.argv[1]) if len(sys.argv) > 1 else 2000), indent=2))
