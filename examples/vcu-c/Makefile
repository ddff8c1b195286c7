# make -C examples/vcu-c: builds ./vcu from vcu.c and the C client library (clients/c).
# SecOC is on by default when the DBC has VCU_StatusAuth (the authenticated network);
# EVSIL_SECOC=0|1 in the environment decides at run time.
LIB := ../../clients/c
CC ?= cc
CFLAGS ?= -O2 -std=c99 -Wall -Wextra -Wpedantic
SECOC_DEFAULT := $(shell grep -q 'VCU_StatusAuth' ../../dbc/evsil.dbc 2>/dev/null && echo 1 || echo 0)

# The DBC is a prerequisite: a network that gains (or loses) SecOC rebuilds the example.
vcu: vcu.c $(LIB)/evsil.c $(LIB)/evsil.h $(wildcard ../../dbc/evsil.dbc)
	$(CC) $(CFLAGS) -DEVSIL_SECOC_DEFAULT=$(SECOC_DEFAULT) -I$(LIB) -o $@ vcu.c $(LIB)/evsil.c -lm

clean:
	rm -f vcu

.PHONY: clean
