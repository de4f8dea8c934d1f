# Shortcuts for the scripts (each script installs what it needs).
.PHONY: demo test bench-accuracy train-data train

demo:
	scripts/demo.sh

test:
	scripts/test.sh

# Liechtenstein S/M/L/G + cross-scene accuracy benchmark with the configured encoder
# (MODEL=models/x.onnx for another); report in reports/accuracy/<model>/.
bench-accuracy:
	scripts/bench_accuracy.sh $(MODEL)

# Optional: the trained encoder (needs PyTorch; see training/README.md).
train-data:
	STEPS="world drives" scripts/bench_accuracy.sh
	scripts/train_encoder.sh --data-only

train:
	scripts/train_encoder.sh
