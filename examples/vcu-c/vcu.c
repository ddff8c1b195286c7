/*
 * A PI speed controller as the VCU under test, on clients/c/evsil.{h,c}.
 *
 *   make -C examples/vcu-c && evsil run nedc --vcu examples/vcu-c/vcu
 *
 * It follows the drive cycle evsil run writes to EVSIL_CYCLE (time_s,speed_kmh), reads
 * ESC_State.VehicleSpeed and MCU_State's torque capability, and sends VCU_MotorCmd,
 * VCU_BrakeCmd and VCU_Status (E2E and SecOC protected) every tick, in lockstep or in real
 * time (EVSIL_MODE). The node arguments evsil run appends are read where useful
 * (--bus, --mode, --session, --report) and otherwise ignored; at the end it writes the node
 * report evsil run asks for (--report FILE or EVSIL_REPORT: RUN/vcu.json).
 */
#include "evsil.h"

#include <errno.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* The drive cycle: as many rows as the file has (range-cltc's cycle.csv has some 359 000), times in order. */
typedef struct {
    double *t, *v;
    size_t n, cap;
} cycle;

typedef struct {
    cycle cyc;
    size_t at_now, at_ahead, at_behind; /* where the last look-up of t, t + 0.5 s and t - 0.5 s stopped */
    evsil_vcu_tx tx;
    double kp, ki, integral;
    double speed_kmh, max_drive_nm, max_regen_nm;
    bool seen_mcu, seen_esc, seen_bms;
    evsil_run_stats stats; /* the run's counts: the node report (--report / EVSIL_REPORT) */
} vcu;

/* Motor torque per m/s^2 of the default vehicle (1800 kg, wheel 0.3 m, ratio 11.886): a feed-forward. */
static const double NM_PER_MPS2 = 45.0;
/* Reducer ratio: motor torque -> wheel torque, for the hydraulic brake's share. */
static const double GEAR_RATIO = 11.886;

/* Reads the CSV time_s,speed_kmh (the header and other lines that are not two numbers are skipped). 0, or -1
 * with the reason on stderr. */
static int load_cycle(cycle *c, const char *path) {
    FILE *f = fopen(path, "r");
    if (!f) {
        fprintf(stderr, "vcu: cannot read the drive cycle %s: %s\n", path, strerror(errno));
        return -1;
    }
    char line[256];
    unsigned long lineno = 0;
    c->n = 0;
    while (fgets(line, sizeof line, f)) {
        lineno++;
        double t, v;
        if (sscanf(line, "%lf,%lf", &t, &v) != 2) continue;
        if (!isfinite(t) || !isfinite(v) || (c->n > 0 && t < c->t[c->n - 1])) {
            fprintf(stderr, "vcu: %s line %lu: %s: a drive cycle is rows time_s,speed_kmh of finite numbers, times "
                            "in order\n", path, lineno, isfinite(t) && isfinite(v) ? "the time goes back" : "not a number");
            fclose(f);
            return -1;
        }
        if (c->n == c->cap) {
            size_t cap = c->cap ? 2 * c->cap : 4096;
            double *nt = cap < ((size_t)-1) / sizeof(double) ? realloc(c->t, cap * sizeof(double)) : NULL;
            if (nt) c->t = nt;
            double *nv = nt ? realloc(c->v, cap * sizeof(double)) : NULL;
            if (!nv) {
                fprintf(stderr, "vcu: out of memory reading the drive cycle %s (%zu rows)\n", path, c->n);
                fclose(f);
                return -1;
            }
            c->v = nv;
            c->cap = cap;
        }
        c->t[c->n] = t;
        c->v[c->n] = v;
        c->n++;
    }
    fclose(f);
    if (c->n < 2) {
        fprintf(stderr, "vcu: %s: a drive cycle needs at least two rows time_s,speed_kmh\n", path);
        return -1;
    }
    return 0;
}

/* The speed at t: linear between rows, the first row's before it, the last one's after. *at is where the last
 * look-up stopped: each tick moves it a row or two (either way), not a scan from the start per look-up. The
 * row found is the first i >= 1 with t[i] >= t, as a scan from the start finds it. */
static double target_at(const cycle *c, double t, size_t *at) {
    if (t <= c->t[0]) return c->v[0];
    size_t i = *at < 1 ? 1 : (*at > c->n ? c->n : *at);
    while (i > 1 && c->t[i - 1] >= t) i--;
    while (i < c->n && c->t[i] < t) i++;
    *at = i;
    if (i >= c->n) return c->v[c->n - 1];
    double a = (t - c->t[i - 1]) / (c->t[i] - c->t[i - 1]);
    return c->v[i - 1] + a * (c->v[i] - c->v[i - 1]);
}

static int vcu_tick(void *user, uint64_t index, const evsil_frame *in, int n_in, evsil_frame *out, int max_out) {
    vcu *s = user;
    for (int i = 0; i < n_in; i++) {
        const evsil_frame *f = &in[i];
        bool protected_ = f->id == EVSIL_ID_ESC_STATE || f->id == EVSIL_ID_MCU_STATE || f->id == EVSIL_ID_BMS_STATE;
        if (!protected_) continue; /* SIL_Plant* frames: not read here */
        if (!evsil_e2e_ok(f)) {
            s->stats.e2e_rejected++; /* counted in the node report */
            continue;
        }
        if (f->id == EVSIL_ID_ESC_STATE && f->len == 6) {
            s->speed_kmh = (double)evsil_get_signed(f->data, 16, 16) * 0.01;
            s->seen_esc = true;
        } else if (f->id == EVSIL_ID_MCU_STATE && f->len == 8) {
            s->max_drive_nm = (double)evsil_get_raw(f->data, 38, 8) * 2.0;
            s->max_regen_nm = (double)evsil_get_raw(f->data, 46, 8) * 2.0;
            s->seen_mcu = true;
        } else if (f->id == EVSIL_ID_BMS_STATE) {
            s->seen_bms = true;
        }
    }
    const double dt = 0.01, t = (double)index * dt;
    double target = target_at(&s->cyc, t, &s->at_now);
    double accel = (target_at(&s->cyc, t + 0.5, &s->at_ahead) - target_at(&s->cyc, t - 0.5, &s->at_behind)) / 3.6; /* m/s^2 */
    bool ready = s->seen_mcu && s->seen_esc && s->seen_bms;
    double torque = 0, hyd = 0;
    int mode = 0, state = ready ? 2 : 0;
    if (ready) {
        double e = target - s->speed_kmh;
        if (target < 0.1 && s->speed_kmh < 0.5) {
            s->integral = 0; /* standstill: hold with the brake */
            hyd = 400;
        } else {
            s->integral += s->ki * e * dt;
            if (s->integral > 100) s->integral = 100;
            if (s->integral < -100) s->integral = -100;
            double u = s->kp * e + s->integral + NM_PER_MPS2 * accel;
            if (u >= 0) {
                torque = u < s->max_drive_nm ? u : s->max_drive_nm;
            } else {
                torque = -u < s->max_regen_nm ? u : -s->max_regen_nm;
                hyd = (-u - (-torque)) * GEAR_RATIO;
            }
        }
        mode = torque < 0 ? 2 : 1;
    }
    double throttle = torque > 0 && s->max_drive_nm > 0 ? 100.0 * torque / s->max_drive_nm : 0;
    double brake = torque < 0 || hyd > 0 ? fmin(100.0, (hyd / GEAR_RATIO - fmin(torque, 0)) / 3.0) : 0;
    if (max_out < 4) return 0;
    return evsil_vcu_frames(&s->tx, mode, torque, hyd, state, throttle, brake, target, out);
}

static const char *arg_or_env(int argc, char **argv, const char *flag, const char *env, const char *dflt) {
    for (int i = 1; i + 1 < argc; i++)
        if (strcmp(argv[i], flag) == 0) return argv[i + 1];
    const char *e = getenv(env);
    return e ? e : dflt;
}

int main(int argc, char **argv) {
    static vcu s;
    const char *bus_url = arg_or_env(argc, argv, "--bus", "EVSIL_BUS", "udp");
    const char *mode = arg_or_env(argc, argv, "--mode", "EVSIL_MODE", "lockstep");
    const char *cycle_path = arg_or_env(argc, argv, "--cycle", "EVSIL_CYCLE", NULL);
    s.kp = atof(arg_or_env(argc, argv, "--kp", "VCU_KP", "150"));
    s.ki = atof(arg_or_env(argc, argv, "--ki", "VCU_KI", "50"));
    for (int i = 1; i < argc; i++)
        if (strcmp(argv[i], "--realtime") == 0) mode = "realtime";
    if (!cycle_path) {
        fprintf(stderr, "vcu: no drive cycle: give --cycle FILE or EVSIL_CYCLE (evsil run sets it), a CSV time_s,speed_kmh\n");
        return 2;
    }
    if (load_cycle(&s.cyc, cycle_path) != 0) return 2;
    char err[256];
    if (evsil_vcu_tx_init(&s.tx, err, sizeof err) != 0) {
        fprintf(stderr, "vcu: SecOC keys: %s\n", err);
        return 2;
    }
    for (int i = 1; i < argc; i++)
        if (strcmp(argv[i], "--no-secoc") == 0) s.tx.secoc.enabled = false;
    evsil_bus bus;
    if (evsil_bus_open(&bus, bus_url, err, sizeof err) != 0) {
        fprintf(stderr, "vcu: %s\n", err);
        return 2;
    }
    evsil_run_opts o;
    evsil_run_opts_default(&o);          /* EVSIL_SESSION, EVSIL_REPORT */
    evsil_run_opts_args(&o, argc, argv); /* --session HEX, --report FILE */
    o.stats = &s.stats;
    fprintf(stderr, "vcu: PI kp %g ki %g, %s, %s, session %04x, SecOC %s\n", s.kp, s.ki, bus.desc, mode, o.session,
            s.tx.secoc.enabled ? "on" : "off");
    int rc = strcmp(mode, "realtime") == 0 ? evsil_run_realtime(&bus, &o, vcu_tick, &s)
                                           : evsil_run_lockstep(&bus, &o, vcu_tick, &s);
    evsil_bus_close(&bus);
    return rc;
}
