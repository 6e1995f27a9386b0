/* ssp_node IFACE [--fd] [--idle-solve-ms N]
 *
 * The C port as a SocketCAN device: measurement and ephemeris frames in, solution frames out,
 * with the reference node's checks, reassembly, counters and control frames (node_core.c).
 * Prints "ssp_node: listening on IFACE" on stderr when its socket is bound (the harness waits
 * for an answer to CTRL_SOLVE, so that line is for people), and one line per solve on stdout
 * after its frames have been sent. SIGTERM or SIGINT end it (exit 0). */
#define _DEFAULT_SOURCE   /* struct ifreq, with POSIX's clock_gettime, poll and sigaction */
#include <errno.h>
#include <net/if.h>
#include <poll.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/uio.h>
#include <unistd.h>

#include <linux/can.h>
#include <linux/can/raw.h>

#include "node_core.h"

static ssp_workspace_t workspace;   /* the solver's whole memory: one static struct */
static node_t node;
static volatile sig_atomic_t stop_requested;

static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

static int send_can(void *ctx, uint32_t id, const uint8_t *data, size_t len)
{
    struct can_frame f;
    int sock = *(int *)ctx;
    memset(&f, 0, sizeof f);
    f.can_id = id;
    f.can_dlc = (uint8_t)len;
    memcpy(f.data, data, len);
    if (write(sock, &f, sizeof f) != (ssize_t)sizeof f) {
        fprintf(stderr, "ssp_node: could not send frame 0x%03X: %s\n", (unsigned)id, strerror(errno));
        return -1;
    }
    return 0;
}

static int usage(void)
{
    fprintf(stderr, "usage: ssp_node IFACE [--fd] [--idle-solve-ms N]\n"
                    "  the SSP solver's C port as a SocketCAN node on IFACE (e.g. vcan0)\n"
                    "  --fd               accept CAN FD frames (MEAS_FD, EPH_FD)\n"
                    "  --idle-solve-ms N  solve when the bus has been idle N ms with new data (500; 0: never)\n");
    return 2;
}

int main(int argc, char **argv)
{
    const char *iface = NULL;
    int fd = 0, sock, k, enable = 1, solves = 0;
    uint32_t dropped = 0, dropped_reported = 0;   /* frames the kernel dropped (SO_RXQ_OVFL) */
    long idle_ms = 500;
    struct ifreq ifr;
    struct sockaddr_can addr;
    struct sigaction sa;
    for (k = 1; k < argc; k++) {
        if (strcmp(argv[k], "--fd") == 0) {
            fd = 1;
        } else if (strcmp(argv[k], "--idle-solve-ms") == 0 && k + 1 < argc) {
            char *end;
            idle_ms = strtol(argv[++k], &end, 10);
            if (*end != '\0' || idle_ms < 0) {
                fprintf(stderr, "ssp_node: error: --idle-solve-ms takes a number of milliseconds, got '%s'\n",
                        argv[k]);
                return 2;
            }
        } else if (argv[k][0] == '-' || iface != NULL) {
            return usage();
        } else {
            iface = argv[k];
        }
    }
    if (iface == NULL)
        return usage();
    if (strlen(iface) >= IFNAMSIZ) {
        fprintf(stderr, "ssp_node: error: interface name '%s' is longer than %d characters\n", iface, IFNAMSIZ - 1);
        return 2;
    }
    sock = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (sock < 0) {
        fprintf(stderr, "ssp_node: error: no SocketCAN here (socket: %s)\n", strerror(errno));
        return 2;
    }
    memset(&ifr, 0, sizeof ifr);
    strcpy(ifr.ifr_name, iface);
    if (ioctl(sock, SIOCGIFINDEX, &ifr) < 0) {
        fprintf(stderr, "ssp_node: error: no CAN interface '%s' (%s)\n", iface, strerror(errno));
        return 2;
    }
    if (fd && setsockopt(sock, SOL_CAN_RAW, CAN_RAW_FD_FRAMES, &enable, sizeof enable) < 0) {
        fprintf(stderr, "ssp_node: error: '%s' does not take CAN FD frames (%s)\n", iface, strerror(errno));
        return 2;
    }
    /* the receive queue must hold every frame that arrives while a solve runs (a pass-end solve
     * takes ~0.5 s under an emulated CPU, while the harness streams as fast as the bus goes; the
     * default ~200 KB dropped 91 of 562 groups in the vcan VM): 8 MB, forced where we may */
    {
        int rcvbuf = 8 * 1024 * 1024;
        if (setsockopt(sock, SOL_SOCKET, SO_RCVBUFFORCE, &rcvbuf, sizeof rcvbuf) < 0)
            setsockopt(sock, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf);
        /* and the kernel's count of frames it still had to drop, reported (nothing lost silently) */
        setsockopt(sock, SOL_SOCKET, SO_RXQ_OVFL, &enable, sizeof enable);
    }
    memset(&addr, 0, sizeof addr);
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (bind(sock, (struct sockaddr *)&addr, sizeof addr) < 0) {
        fprintf(stderr, "ssp_node: error: cannot bind to '%s' (%s)\n", iface, strerror(errno));
        return 2;
    }
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    node_init(&node, &workspace, fd, idle_ms, send_can, &sock);
    fprintf(stderr, "ssp_node: listening on %s (%s), workspace %lu bytes (N_MAX %d, K_MAX %d)\n", iface,
            fd ? "FD" : "classic", (unsigned long)sizeof workspace, SSP_N_MAX, SSP_K_MAX);
    fflush(stderr);
    while (!stop_requested) {
        struct pollfd p;
        p.fd = sock;
        p.events = POLLIN;
        p.revents = 0;
        if (poll(&p, 1, 20) > 0 && (p.revents & POLLIN)) {
            struct canfd_frame f;
            struct iovec iov;
            struct msghdr msg;
            struct cmsghdr *cm;
            char ctrl[CMSG_SPACE(sizeof(uint32_t))];
            ssize_t got;
            iov.iov_base = &f;
            iov.iov_len = sizeof f;
            memset(&msg, 0, sizeof msg);
            msg.msg_iov = &iov;
            msg.msg_iovlen = 1;
            msg.msg_control = ctrl;
            msg.msg_controllen = sizeof ctrl;
            got = recvmsg(sock, &msg, 0);
            for (cm = CMSG_FIRSTHDR(&msg); cm != NULL; cm = CMSG_NXTHDR(&msg, cm))
                if (cm->cmsg_level == SOL_SOCKET && cm->cmsg_type == SO_RXQ_OVFL)
                    memcpy(&dropped, CMSG_DATA(cm), sizeof dropped);
            if (got == (ssize_t)CAN_MTU || got == (ssize_t)CANFD_MTU) {
                int special = (f.can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG)) != 0;
                node_frame(&node, f.can_id & CAN_EFF_MASK, special, f.data, f.len, (long)node_clock_ms());
            }
        }
        node_poll(&node, (long)node_clock_ms());
        if (node.n_solves != solves) {
            solves = node.n_solves;
            printf("ssp_node: solve %d: status %s, %d rows, %.3f ms, x %.3f %.3f %.3f\n", solves,
                   ssp_status_name(node.last_status), workspace.n_meas, node.last_latency_ms,
                   node.last_status >= 0 ? workspace.x[0] : 0.0, node.last_status >= 0 ? workspace.x[1] : 0.0,
                   node.last_status >= 0 ? workspace.x[2] : 0.0);
            fflush(stdout);
        }
        if (dropped != dropped_reported) {
            fprintf(stderr, "ssp_node: the socket's receive queue overflowed: %lu frames dropped so far\n",
                    (unsigned long)dropped);
            dropped_reported = dropped;
        }
    }
    close(sock);
    return 0;
}
