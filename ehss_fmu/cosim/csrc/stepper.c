/* The master's native parts (ehss_fmu/cosim/stepper.py): its stepping loop (the Python
 * loop in master.py is its twin and the fallback) and its logger proxy (at the end).
 *
 * At each communication point t_k = t0 + k h, k = k_from .. k_to:
 *   every port's output buffer is copied into its row k;
 *   Jacobi (and the last point of either order): every fed port gets its inputs from the
 *   outputs of t_k (fmi2SetReal), its input buffer is copied into row k; at k = n_steps
 *   the run ends there; otherwise every port steps (fmi2DoStep) and then reads its
 *   outputs (fmi2GetReal);
 *   Gauss-Seidel: port by port in the sequence, feed (as above), step, read.
 * A call whose status is above fmi2Warning stops the loop: *stop says at which k, which
 * port, which call and with what status, and what the log counter held when step k
 * began (the Python side names the FMU's messages from there on).
 *
 * The calls go through the FMUs' own function pointers, the same calls with the same
 * buffers as the Python loop, so the two produce the same results bit for bit.
 */
#include <stdarg.h>
#include <stddef.h>
#include <stdio.h>
#include <string.h>

#ifndef EHSS_KERNEL_HASH
#define EHSS_KERNEL_HASH ""
#endif

typedef int (*do_step_fn)(void *, double, double, int);
typedef int (*get_real_fn)(void *, const unsigned int *, size_t, double *);
typedef int (*set_real_fn)(void *, const unsigned int *, size_t, const double *);

enum { FMI2_WARNING = 1, FMI2_TRUE = 1 };
enum { CALL_GET = 0, CALL_SET = 1, CALL_STEP = 2 };

typedef struct {
    void *handle;
    void *do_step, *get_real, *set_real;
    const unsigned int *out_vrs;
    size_t n_out;
    double *out;
    const unsigned int *in_vrs;
    size_t n_in;
    double *inp;
    size_t n_feeds;
    const long *feeds; /* (input slot, source port, source output slot) per connection */
    double *out_rows;  /* (n_steps + 1) x n_out, row-major */
    double *in_rows;   /* (n_steps + 1) x n_in */
} ehss_port;

typedef struct {
    long k;      /* the communication point whose call failed */
    long port;   /* index of the port */
    long call;   /* CALL_GET, CALL_SET or CALL_STEP */
    long status; /* the FMI status it returned */
    long logged; /* the log counter when step k began */
} ehss_stop;

const char *ehss_stepper_kernel_hash(void) { return EHSS_KERNEL_HASH; }
long ehss_stepper_port_size(void) { return (long)sizeof(ehss_port); }
long ehss_stepper_stop_size(void) { return (long)sizeof(ehss_stop); }

static int fail(ehss_stop *stop, long k, long port, long call, int status, long logged)
{
    stop->k = k;
    stop->port = port;
    stop->call = call;
    stop->status = status;
    stop->logged = logged;
    return 1;
}

static int feed(ehss_port *ports, ehss_port *p, long k)
{
    for (size_t f = 0; f < p->n_feeds; f++) {
        const long *c = p->feeds + 3 * f;
        p->inp[c[0]] = ports[c[1]].out[c[2]];
    }
    int status = ((set_real_fn)p->set_real)(p->handle, p->in_vrs, p->n_in, p->inp);
    if (status > FMI2_WARNING)
        return status;
    memcpy(p->in_rows + (size_t)k * p->n_in, p->inp, p->n_in * sizeof(double));
    return 0;
}

static int read_outputs(ehss_port *p)
{
    if (!p->n_out)
        return 0;
    int status = ((get_real_fn)p->get_real)(p->handle, p->out_vrs, p->n_out, p->out);
    return status > FMI2_WARNING ? status : 0;
}

/* Steps k_from .. k_to (k_to <= n_steps). Returns 0 when k_to is done (k = n_steps ends
 * the run), 1 when a call failed (*stop filled). *logged is the log counter the FMUs'
 * logger advances (read at the start of every step). */
int ehss_stepper_run(ehss_port *ports, long n_ports, const long *seq, int jacobi, double t0,
                     double h, long k_from, long k_to, long n_steps, const long *logged,
                     ehss_stop *stop)
{
    for (long k = k_from; k <= k_to; k++) {
        double t = t0 + (double)k * h;
        long before = *logged;
        int status;
        for (long i = 0; i < n_ports; i++) {
            ehss_port *p = ports + i;
            if (p->n_out)
                memcpy(p->out_rows + (size_t)k * p->n_out, p->out, p->n_out * sizeof(double));
        }
        if (jacobi || k == n_steps) {
            for (long i = 0; i < n_ports; i++)
                if (ports[i].n_in && (status = feed(ports, ports + i, k)))
                    return fail(stop, k, i, CALL_SET, status, before);
            if (k == n_steps)
                return 0;
            for (long i = 0; i < n_ports; i++) {
                ehss_port *p = ports + i;
                status = ((do_step_fn)p->do_step)(p->handle, t, h, FMI2_TRUE);
                if (status > FMI2_WARNING)
                    return fail(stop, k, i, CALL_STEP, status, before);
            }
            for (long i = 0; i < n_ports; i++)
                if ((status = read_outputs(ports + i)))
                    return fail(stop, k, i, CALL_GET, status, before);
        } else {
            for (long s = 0; s < n_ports; s++) {
                long i = seq[s];
                ehss_port *p = ports + i;
                if (p->n_in && (status = feed(ports, p, k)))
                    return fail(stop, k, i, CALL_SET, status, before);
                status = ((do_step_fn)p->do_step)(p->handle, t, h, FMI2_TRUE);
                if (status > FMI2_WARNING)
                    return fail(stop, k, i, CALL_STEP, status, before);
                if ((status = read_outputs(p)))
                    return fail(stop, k, i, CALL_GET, status, before);
            }
        }
    }
    return 0;
}

/* The logger proxy. An FMU's logger takes a printf format and its arguments, which a
 * ctypes callback cannot receive. fmpy's proxy (fmpy.logging.addLoggerProxy) formats
 * them but sends every message of the process to one global target, the logger most
 * recently registered with it: a later registration steals the messages of runs in
 * progress, and once that logger is freed the next message calls freed memory (a
 * segfault, e.g. an FMU on fmpy's default callbacks logging after a run_ssp). This one
 * sends each message to the target in the callbacks' componentEnvironment, which the
 * FMU hands back with every message. */
typedef void (*target_logger_fn)(void *, const char *, int, const char *, const char *);

typedef struct {
    void *logger; /* target_logger_fn: the run's Python logger (a ctypes callback) */
    void *env;    /* passed to it as its first argument */
} ehss_log_target;

long ehss_stepper_log_target_size(void) { return (long)sizeof(ehss_log_target); }

void ehss_log_proxy(void *componentEnvironment, const char *instance, int status,
                    const char *category, const char *message, ...)
{
    ehss_log_target *target = (ehss_log_target *)componentEnvironment;
    char text[16384];
    va_list args;
    if (!target || !target->logger)
        return;
    va_start(args, message);
    vsnprintf(text, sizeof text, message ? message : "", args);
    va_end(args);
    ((target_logger_fn)target->logger)(target->env, instance, status, category, text);
}
