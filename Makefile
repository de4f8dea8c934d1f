# Shortcuts for the scripts (each script installs what it needs).
.PHONY: demo test bench-accuracy bench-robust train-data train train-robust train-distilled train-distilled-xs train-v4-small train-v5-small

demo:
	scripts/demo.sh

test:
	scripts/test.sh

# Liechtenstein S/M/L/G + cross-scene accuracy benchmark with the configured encoder
# (MODEL=models/x.onnx for another); report in reports/accuracy/<model>/.
bench-accuracy:
	scripts/bench_accuracy.sh $(MODEL)

# Issue 17's robustness benchmark over four drive seeds per row (sensors, cities, rural test,
# tiny and roads-only maps, gap table); report in reports/accuracy/robust/<model>.md.
bench-robust:
	scripts/bench_robust.sh $(MODEL)

# Optional: the trained encoder (needs PyTorch; see training/README.md).
train-data:
	STEPS="world drives" scripts/bench_accuracy.sh
	scripts/train_encoder.sh --data-only

train:
	scripts/train_encoder.sh

# Optional: the sensor-robust encoder l2rsi-cnn-v3 (sensor-randomised drives in two regions).
train-robust:
	scripts/train_robust.sh

# Optional: l2rsi-cnn-v3-small, v3 distilled into half its width (the default encoder).
train-distilled:
	scripts/train_distilled.sh

# Issue 17: v3 distilled into half its width on three regions (Andorra's towns added, Liechtenstein's
# south held back as the rural test; models/l2rsi-cnn-v4-small.md).
train-v4-small:
	NAME=l2rsi-cnn-v4-small TEACHER=models/l2rsi-cnn-v3.onnx ANDORRA_DRIVES=3 HOLD_BACK=1 scripts/train_distilled.sh

# v4-small's data and recipe plus the map-side gap augmentation (issue 17: older maps of
# Liechtenstein and Andorra at severities 1 and 2, half the pairs).
train-v5-small:
	NAME=l2rsi-cnn-v5-small TEACHER=models/l2rsi-cnn-v3.onnx ANDORRA_DRIVES=3 HOLD_BACK=1 GAP_SEVERITIES="1 2" scripts/train_distilled.sh

# Optional: l2rsi-cnn-v3-xs, v3-small distilled into half its width again (a throughput option).
train-distilled-xs:
	NAME=l2rsi-cnn-v3-xs CHANNELS=8,16,32,64 TEACHER=models/l2rsi-cnn-v3-small.onnx scripts/train_distilled.sh
