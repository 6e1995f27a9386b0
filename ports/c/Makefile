# The C99 port of the SSP solver: `make` builds everything for the host into build/ with the
# system cc. Targets:
#   all (default)   build/libssp.a (the port at its default sizes) and the vector runners:
#                   build/ssp_vectors_run      -O2, -ffp-contract=off (no fused multiply-add)
#                   build/ssp_vectors_run_fma  -O2, -ffp-contract=fast (+ -mfma where the CPU has it)
#                   build/ssp_vectors_run_os   -Os, -ffp-contract=off
#                   build/ssp_vectors_run_mut1 / _mut2   deliberate model errors (SSP_MUTATION 1: no
#                   Sagnac term; 2: no light-time factor), which the vector check must catch
#   check VECTORS=DIR   run each runner on DIR and compare with `ssp-vectors check` (needs the
#                   Python package installed; the mutants must fail)
#   clean
CC ?= cc
WARN = -std=c99 -Wall -Wextra -Werror -pedantic
OPT ?= -O2
# x86-64 compilers fuse multiply-adds only when told the CPU has FMA
FMA_ARCH ?= $(shell grep -qw fma /proc/cpuinfo 2>/dev/null && echo -mfma)
BUILD = build
INC = -Iinclude -Isrc -Itools
SRC = $(wildcard src/*.c)
HDR = $(wildcard include/*.h src/*.h tools/*.h)
RUNNERS = $(BUILD)/ssp_vectors_run $(BUILD)/ssp_vectors_run_fma $(BUILD)/ssp_vectors_run_os \
          $(BUILD)/ssp_vectors_run_mut1 $(BUILD)/ssp_vectors_run_mut2

.PHONY: all check clean
all: $(BUILD)/libssp.a $(RUNNERS)

$(BUILD):
	mkdir -p $(BUILD)

$(BUILD)/obj/%.o: src/%.c $(HDR) | $(BUILD)
	mkdir -p $(BUILD)/obj
	$(CC) $(WARN) $(OPT) -ffp-contract=off $(INC) -c $< -o $@

$(BUILD)/libssp.a: $(patsubst src/%.c,$(BUILD)/obj/%.o,$(SRC))
	$(AR) rcs $@ $^

# one runner: the case function compiled at each workspace size the vector set uses (the unity
# build leaves the port's unused entry points unused, hence -Wno-unused-function there only)
define runner
$(BUILD)/ssp_vectors_run$(1): tools/vectors_run.c tools/vectors_case.c $(SRC) $(HDR) | $(BUILD)
	$(CC) $(WARN) $(2) $(INC) -c tools/vectors_run.c -o $(BUILD)/vr$(1).o
	$(CC) $(WARN) -Wno-unused-function $(2) $(INC) -DSSP_N_MAX=2048 -DSSP_K_MAX=4 \
	    -DVEC_RUN_CASE=vec_run_case_n2048_k4 -c tools/vectors_case.c -o $(BUILD)/vc2048$(1).o
	$(CC) $(WARN) -Wno-unused-function $(2) $(INC) -DSSP_N_MAX=16 -DSSP_K_MAX=4 \
	    -DVEC_RUN_CASE=vec_run_case_n16_k4 -c tools/vectors_case.c -o $(BUILD)/vc16$(1).o
	$(CC) -o $$@ $(BUILD)/vr$(1).o $(BUILD)/vc2048$(1).o $(BUILD)/vc16$(1).o -lm
endef
$(eval $(call runner,,$(OPT) -ffp-contract=off))
$(eval $(call runner,_fma,$(OPT) -ffp-contract=fast $(FMA_ARCH)))
$(eval $(call runner,_os,-Os -ffp-contract=off))
$(eval $(call runner,_mut1,$(OPT) -ffp-contract=off -DSSP_MUTATION=1))
$(eval $(call runner,_mut2,$(OPT) -ffp-contract=off -DSSP_MUTATION=2))

VECTORS ?= ../../vectors/golden
SSP_VECTORS ?= ssp-vectors
check: $(RUNNERS)
	@for r in ssp_vectors_run ssp_vectors_run_fma ssp_vectors_run_os; do \
	    $(BUILD)/$$r $(VECTORS) > $(BUILD)/$$r.json && $(SSP_VECTORS) check $(VECTORS) $(BUILD)/$$r.json \
	    && echo "$$r: all cases pass" || exit 1; done
	@for r in ssp_vectors_run_mut1 ssp_vectors_run_mut2; do \
	    $(BUILD)/$$r $(VECTORS) > $(BUILD)/$$r.json; \
	    if $(SSP_VECTORS) check $(VECTORS) $(BUILD)/$$r.json > $(BUILD)/$$r.check; then \
	        echo "$$r: the mutant passed the vectors"; exit 1; \
	    else echo "$$r: caught ($$(wc -l < $(BUILD)/$$r.check) mismatches)"; fi; done

clean:
	rm -rf $(BUILD)
