# The C examples against the mujoco==4.0.1 Python wheel's libmujoco and librsca from cargo.
#
#   make -C examples/c                 # builds librsca (cargo build -p rsca-c), then the examples
#   make -C examples/c PYTHON=python3  # another interpreter with `pip install mujoco==4.0.1`
#
# MuJoCo: the headers and libmujoco.so.4.0.1 inside the wheel's package directory, found by
# asking PYTHON (the repository's .venv if it has one) where `import mujoco` lives.
# librsca: the cargo target directory (`cargo metadata`), profile PROFILE (debug, or release
# with CARGO_FLAGS=--release PROFILE=release). Both are linked with an rpath, so the
# binaries run from anywhere without LD_LIBRARY_PATH.

ROOT := $(abspath $(CURDIR)/../..)
PYTHON ?= $(firstword $(wildcard $(ROOT)/.venv/bin/python) python3)
MUJOCO_DIR ?= $(shell $(PYTHON) -c "import mujoco, os; print(os.path.dirname(mujoco.__file__))" 2>/dev/null)
CARGO ?= cargo
CARGO_FLAGS ?=
PROFILE ?= debug
TARGET_DIR ?= $(shell cd $(ROOT) && $(CARGO) metadata --format-version 1 --no-deps 2>/dev/null | $(PYTHON) -c 'import json, sys; print(json.load(sys.stdin)["target_directory"])')
RSCA_LIB_DIR ?= $(TARGET_DIR)/$(PROFILE)

CC ?= cc
CFLAGS ?= -O2 -g -Wall -Wextra -std=c11
CPPFLAGS += -I$(ROOT)/bindings/c/include -I$(MUJOCO_DIR)/include \
            -DRSCA_EXAMPLE_DIR='"$(CURDIR)"'
LDLIBS += -L$(RSCA_LIB_DIR) -lrsca -Wl,-rpath,$(RSCA_LIB_DIR) \
          $(MUJOCO_DIR)/libmujoco.so.4.0.1 -Wl,-rpath,$(MUJOCO_DIR) -lm -lpthread

EXAMPLES := inverted_pendulum control_callback

all: check $(EXAMPLES)

check:
	@test -n "$(MUJOCO_DIR)" -a -f "$(MUJOCO_DIR)/libmujoco.so.4.0.1" || { \
	  echo "MuJoCo not found: '$(PYTHON) -c \"import mujoco\"' must work with mujoco==4.0.1" \
	       "(pip install mujoco==4.0.1, or make PYTHON=... / MUJOCO_DIR=...)" >&2; exit 1; }
	@test -n "$(TARGET_DIR)" || { echo "cargo metadata failed (is cargo on PATH?)" >&2; exit 1; }

# cargo decides whether librsca is current (a no-op when it is); CARGO_BUILD=0 links the
# librsca in RSCA_LIB_DIR as it is.
CARGO_BUILD ?= 1
librsca:
ifneq ($(CARGO_BUILD),0)
	cd $(ROOT) && $(CARGO) build -p rsca-c $(CARGO_FLAGS)
endif

%: %.c pendulum.h $(ROOT)/bindings/c/include/rsca.h librsca
	$(CC) $(CPPFLAGS) $(CFLAGS) -o $@ $< $(LDLIBS)

clean:
	rm -f $(EXAMPLES)

.PHONY: all check librsca clean
