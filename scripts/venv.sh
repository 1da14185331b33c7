# Sourced by test.sh and demo.sh: create/enter .venv and install torch (CPU). Run from the repository root.
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
. .venv/bin/activate
python -m pip install -q --upgrade pip
# Pinned: a bare `torch` pulls a multi-GB build (torch's default index serves the multi-GB CUDA build).
python -m pip install -q torch==2.14.1 torchvision==0.29.1
