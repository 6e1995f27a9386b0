/* The SSP node's logic, as firmware_ref/can/node.py has it, without an operating system: frames
 * in (node_frame), solution frames out through the caller's send function, a clock in
 * milliseconds from the caller. Bounded state: NODE_REASSEMBLY_SLOTS classic groups and
 * NODE_EPH_SLOTS segments being reassembled, NODE_REORDER_DEPTH complete groups waiting to be put
 * in time order, and the solver's workspace (one static struct: ssp_workspace.h). */
#ifndef NODE_CORE_H
#define NODE_CORE_H

#include <stddef.h>
#include <stdint.h>

#include "ssp.h"
#include "ssp_dbc.h"

#define NODE_REASSEMBLY_SLOTS 8
#define NODE_EPH_SLOTS 2
#define NODE_REORDER_DEPTH 16
#define NODE_SEQ_MOD 256
#define NODE_RECENT_MAX (4 * NODE_SEQ_MOD)
#define NODE_CLASSIC_FRAMES_PER_GROUP 4
#define NODE_CLASSIC_FRAMES_PER_SEGMENT 36
#define NODE_FD_FRAMES_PER_SEGMENT 4
#define NODE_RESET_MAGIC 0xA5
#define NODE_AUTONOMOUS_SOLVE_ID 0

/* every received frame lands in exactly one of the first eight */
typedef struct {
    long frames_received, frames_bad_length, frames_unknown_id, frames_undecodable, frames_ignored;
    long frames_measurement, frames_ephemeris, frames_control, frames_control_rejected, frames_repeated;
    long groups_accepted, groups_duplicate, groups_out_of_order, groups_corrupt, groups_incomplete;
    long groups_rejected, groups_no_ephemeris;
    long segments_accepted, segments_rejected, segments_corrupt, segments_incomplete, segments_duplicate;
    int seq_seen;   /* seq_first, seq_highest valid */
    long seq_first, seq_highest, seq_unique;
} node_counters_t;

typedef struct {
    int used;
    unsigned long order;   /* insertion order: the oldest is evicted first */
    uint8_t seq, have;     /* have: bit per multiplexer received */
    uint8_t data[NODE_CLASSIC_FRAMES_PER_GROUP][8];
} node_group_slot_t;

typedef struct {
    int used;
    unsigned long order;
    uint32_t fid;
    uint8_t seq;
    uint64_t have;
    uint8_t data_c[NODE_CLASSIC_FRAMES_PER_SEGMENT][8];
    uint8_t data_fd[NODE_FD_FRAMES_PER_SEGMENT][64];
} node_segment_slot_t;

typedef struct {
    double t_rx;
    long useq;
    struct ssp_dbc_meas_fd_t raw;
} node_pending_t;

/* the node's outgoing frames: id, payload, length; returns 0 when sent */
typedef int (*node_send_fn)(void *ctx, uint32_t id, const uint8_t *data, size_t len);

typedef struct {
    ssp_workspace_t *ws;
    ssp_settings_t st;
    node_counters_t c;
    node_send_fn send;
    void *send_ctx;
    int fd;
    long idle_solve_ms;
    int solve_at_pass_end, solve_every;
    int have_init;
    double init_ecef[3];
    /* reassembly, reorder window, recently accepted groups */
    unsigned long next_order;
    node_group_slot_t slots[NODE_REASSEMBLY_SLOTS];
    node_segment_slot_t eph_slots[NODE_EPH_SLOTS];
    uint8_t eph_seq_taken[NODE_SEQ_MOD];
    node_pending_t pending[NODE_REORDER_DEPTH + 1];
    int n_pending;
    long recent[NODE_RECENT_MAX + 1];
    int n_recent;
    int last_pass, have_last_pass;
    double last_flushed_t;
    int dirty;
    long last_frame_ms;
    /* pass ids (any 0..15) to state slots, in order of first appearance */
    int pass_ids[SSP_P_MAX];
    int n_pass_ids;
    /* CTRL_CLK_ADJ: each bus pass's reported clock adjustment [ms], held until the solve */
    int clk_adj_held[16];
    double clk_adj_ms[16];
    /* CTRL_ION halves held until their partner (0: alpha, 1: beta): SEQ, time of day, terms */
    int ion_held[2], ion_seq[2];
    double ion_tod0[2], ion_terms[2][4];
    /* the last solve, as it was answered */
    int last_status, n_solves;
    double last_latency_ms;
} node_t;

void node_init(node_t *node, ssp_workspace_t *ws, int fd, long idle_solve_ms, node_send_fn send, void *ctx);
/* one received frame (is_special: an error, remote or extended-id frame) */
void node_frame(node_t *node, uint32_t id, int is_special, const uint8_t *data, size_t len, long now_ms);
/* call periodically: solves when the bus has been idle for idle_solve_ms with new data */
void node_poll(node_t *node, long now_ms);
/* a monotonic clock in milliseconds (fractional), for the solve latency: the platform's */
double node_clock_ms(void);

#endif
