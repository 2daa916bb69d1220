// osd_eval: a small peer harness for ccjax's benchmarks, linked against Debian's
// OpenSubdiv 3.5 package (libosd-dev). Our own code; no OpenSubdiv source is copied.
//
// Catmull-Clark (Sdc::SCHEME_CATMARK), VTX_BOUNDARY_EDGE_ONLY (--edge-and-corner: EDGE_AND_CORNER), adaptive isolation
// (--level, default 10), Gregory-basis end caps, double-precision patches, and
// generateLegacySharpCornerPatches = false unless --legacy-corners is given.
//
// Usage:
//   osd_eval CAGE.obj [--level L] [--legacy-corners] [--order 0|1|2]
//            [--queries Q.txt|Q.bin] [--random N --seed S] [--out OUT.txt|OUT.bin]
//            [--time R]
// Query text file: lines "ptexface u v". Query .bin file: int32 face[N], float64 u[N],
// float64 v[N] (N from the file size, 20 bytes a query).
// --out: per query P (3), then Du Dv (order >= 1), then Duu Duv Dvv (order 2);
//        text (%.17g, one query a line) or raw float64 (.bin, row-major N x 3*nd).
// --time R: time R passes of the per-query evaluation loop, for order 0 (positions)
//        and order 1 (positions + first derivatives), single-threaded, and print one
//        JSON line with the setup times (topology: refiner + adaptive refinement +
//        patch table + patch map; points: primvar refinement + local points, i.e. the
//        cost of new control points) and the list of pass times.
// Cage OBJ: "v x y z" and "f i[/t[/n]] ..." lines (negative indices allowed); every
// other line (vt, vn, t tags, groups...) is ignored.

#include <opensubdiv/far/topologyDescriptor.h>
#include <opensubdiv/far/topologyRefinerFactory.h>
#include <opensubdiv/far/primvarRefiner.h>
#include <opensubdiv/far/patchTableFactory.h>
#include <opensubdiv/far/patchMap.h>
#include <opensubdiv/far/ptexIndices.h>

#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <random>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

using namespace OpenSubdiv;

struct Vertex {
    double p[3];
    void Clear(void * = 0) { p[0] = p[1] = p[2] = 0.0; }
    void AddWithWeight(Vertex const &s, double w) {
        p[0] += w * s.p[0]; p[1] += w * s.p[1]; p[2] += w * s.p[2];
    }
};

static double now() {
    using namespace std::chrono;
    return duration<double>(steady_clock::now().time_since_epoch()).count();
}

static bool ends_with(std::string const &s, std::string const &e) {
    return s.size() >= e.size() && s.compare(s.size() - e.size(), e.size(), e) == 0;
}

struct Cage {
    std::vector<double> xyz;
    std::vector<int> sizes, indices;
    // with --tags: the "t crease 2/1/0 a b s" and "t corner 1/1/0 v s" lines (one entry a
    // line, as ccjax.write_obj writes them)
    std::vector<int> creasePairs, cornerIds;
    std::vector<float> creaseSharp, cornerSharp;
    bool chaikin = false;  // "t creasemethod 0/0/1 chaikin"
};

static Cage read_obj(std::string const &path) {
    std::ifstream in(path);
    if (!in) throw std::runtime_error("cannot open " + path);
    Cage c;
    std::string line;
    while (std::getline(in, line)) {
        std::istringstream ss(line);
        std::string tag;
        if (!(ss >> tag)) continue;
        if (tag == "v") {
            double x, y, z;
            ss >> x >> y >> z;
            c.xyz.push_back(x); c.xyz.push_back(y); c.xyz.push_back(z);
        } else if (tag == "f") {
            std::string tok;
            int n = 0;
            int nv = (int)c.xyz.size() / 3;
            while (ss >> tok) {
                int i = std::atoi(tok.substr(0, tok.find('/')).c_str());
                c.indices.push_back(i < 0 ? nv + i : i - 1);
                ++n;
            }
            c.sizes.push_back(n);
        } else if (tag == "t") {
            std::string name, counts;
            ss >> name >> counts;
            if (name == "crease" && counts == "2/1/0") {
                int a, b; float w;
                ss >> a >> b >> w;
                c.creasePairs.push_back(a); c.creasePairs.push_back(b); c.creaseSharp.push_back(w);
            } else if (name == "corner" && counts == "1/1/0") {
                int a; float w;
                ss >> a >> w;
                c.cornerIds.push_back(a); c.cornerSharp.push_back(w);
            } else if (name == "creasemethod") {
                std::string m;
                ss >> m;
                c.chaikin = m == "chaikin";
            }
        }
    }
    return c;
}

struct Queries {
    std::vector<int> face;
    std::vector<double> u, v;
};

static Queries read_queries(std::string const &path) {
    Queries q;
    if (ends_with(path, ".bin")) {
        std::ifstream in(path, std::ios::binary | std::ios::ate);
        if (!in) throw std::runtime_error("cannot open " + path);
        size_t bytes = (size_t)in.tellg();
        size_t n = bytes / 20;
        in.seekg(0);
        q.face.resize(n); q.u.resize(n); q.v.resize(n);
        in.read((char *)q.face.data(), n * 4);
        in.read((char *)q.u.data(), n * 8);
        in.read((char *)q.v.data(), n * 8);
    } else {
        std::ifstream in(path);
        if (!in) throw std::runtime_error("cannot open " + path);
        int f; double u, v;
        while (in >> f >> u >> v) { q.face.push_back(f); q.u.push_back(u); q.v.push_back(v); }
    }
    return q;
}

struct Evaluator {
    Far::TopologyRefiner *refiner = nullptr;
    Far::PatchTable const *table = nullptr;
    Far::PatchMap *map = nullptr;
    std::vector<Vertex> verts;  // refined vertices then local points
    int numPtex = 0;
    double t_topology = 0, t_points = 0;

    Evaluator(Cage const &cage, int level, bool legacyCorners, bool edgeAndCorner = false) {
        double t0 = now();
        Sdc::Options sdc;
        sdc.SetVtxBoundaryInterpolation(edgeAndCorner ? Sdc::Options::VTX_BOUNDARY_EDGE_AND_CORNER
                                                      : Sdc::Options::VTX_BOUNDARY_EDGE_ONLY);
        sdc.SetCreasingMethod(cage.chaikin ? Sdc::Options::CREASE_CHAIKIN
                                           : Sdc::Options::CREASE_UNIFORM);
        Far::TopologyDescriptor desc;
        desc.numVertices = (int)cage.xyz.size() / 3;
        desc.numFaces = (int)cage.sizes.size();
        desc.numVertsPerFace = cage.sizes.data();
        desc.vertIndicesPerFace = cage.indices.data();
        desc.numCreases = (int)cage.creaseSharp.size();
        desc.creaseVertexIndexPairs = cage.creasePairs.data();
        desc.creaseWeights = cage.creaseSharp.data();
        desc.numCorners = (int)cage.cornerSharp.size();
        desc.cornerVertexIndices = cage.cornerIds.data();
        desc.cornerWeights = cage.cornerSharp.data();
        refiner = Far::TopologyRefinerFactory<Far::TopologyDescriptor>::Create(
            desc, Far::TopologyRefinerFactory<Far::TopologyDescriptor>::Options(Sdc::SCHEME_CATMARK, sdc));
        if (!refiner) throw std::runtime_error("TopologyRefinerFactory failed");
        Far::PatchTableFactory::Options po(level);
        po.SetEndCapType(Far::PatchTableFactory::Options::ENDCAP_GREGORY_BASIS);
        po.SetPatchPrecision<double>();
        po.generateLegacySharpCornerPatches = legacyCorners ? 1 : 0;
        po.useInfSharpPatch = !cage.creaseSharp.empty() || !cage.cornerSharp.empty();
        refiner->RefineAdaptive(po.GetRefineAdaptiveOptions());
        table = Far::PatchTableFactory::Create(*refiner, po);
        map = new Far::PatchMap(*table);
        numPtex = Far::PtexIndices(*refiner).GetNumFaces();
        t_topology = now() - t0;
        set_points(cage.xyz);
    }

    // New control points: refine them through the adaptive levels and compute the local
    // (end-cap) points. This is what OpenSubdiv pays for every new set of control points.
    void set_points(std::vector<double> const &xyz) {
        double t0 = now();
        int nref = refiner->GetNumVerticesTotal();
        int nloc = table->GetNumLocalPoints();
        verts.resize(nref + nloc);
        int n0 = (int)xyz.size() / 3;
        for (int i = 0; i < n0; ++i)
            for (int k = 0; k < 3; ++k) verts[i].p[k] = xyz[3 * i + k];
        Far::PrimvarRefinerReal<double> pr(*refiner);
        Vertex *src = verts.data();
        for (int l = 1; l <= refiner->GetMaxLevel(); ++l) {
            Vertex *dst = src + refiner->GetLevel(l - 1).GetNumVertices();
            pr.Interpolate(l, src, dst);
            src = dst;
        }
        if (nloc) table->GetLocalPointStencilTable<double>()->UpdateValues(verts.data(), verts.data() + nref);
        t_points = now() - t0;
    }

    // order 0: P; 1: P, Du, Dv; 2: + Duu, Duv, Dvv. out: 3 * nd doubles per query.
    void eval(Queries const &q, int order, double *out) const {
        double w[6][20];
        int nd = order == 0 ? 1 : (order == 1 ? 3 : 6);
        size_t n = q.face.size();
        for (size_t i = 0; i < n; ++i) {
            Far::PatchTable::PatchHandle const *h = map->FindPatch(q.face[i], q.u[i], q.v[i]);
            if (!h) throw std::runtime_error("no patch for query");
            if (order == 0)
                table->EvaluateBasis(*h, q.u[i], q.v[i], w[0]);
            else if (order == 1)
                table->EvaluateBasis(*h, q.u[i], q.v[i], w[0], w[1], w[2]);
            else
                table->EvaluateBasis(*h, q.u[i], q.v[i], w[0], w[1], w[2], w[3], w[4], w[5]);
            Far::ConstIndexArray cvs = table->GetPatchVertices(*h);
            double *o = out + i * 3 * nd;
            for (int d = 0; d < 3 * nd; ++d) o[d] = 0.0;
            for (int c = 0; c < cvs.size(); ++c) {
                double const *p = verts[cvs[c]].p;
                for (int d = 0; d < nd; ++d) {
                    double wd = w[d][c];
                    o[3 * d] += wd * p[0]; o[3 * d + 1] += wd * p[1]; o[3 * d + 2] += wd * p[2];
                }
            }
        }
    }
};

int main(int argc, char **argv) {
    try {
        if (argc < 2) {
            std::fprintf(stderr, "usage: %s CAGE.obj [--level L] [--legacy-corners] [--order 0|1|2] "
                                 "[--queries FILE] [--random N --seed S] [--out FILE] [--time R] [--edge-and-corner]\n", argv[0]);
            return 2;
        }
        std::string cagePath = argv[1], qpath, opath;
        int level = 10, order = 1, repeats = 0;
        long nrandom = 0;
        unsigned seed = 0;
        bool legacy = false, edgeCorner = false;
        for (int i = 2; i < argc; ++i) {
            std::string a = argv[i];
            auto next = [&]() -> std::string {
                if (i + 1 >= argc) throw std::runtime_error("missing value after " + a);
                return argv[++i];
            };
            if (a == "--level") level = std::atoi(next().c_str());
            else if (a == "--legacy-corners") legacy = true;
            else if (a == "--edge-and-corner") edgeCorner = true;
            else if (a == "--order") order = std::atoi(next().c_str());
            else if (a == "--queries") qpath = next();
            else if (a == "--random") nrandom = std::atol(next().c_str());
            else if (a == "--seed") seed = (unsigned)std::atol(next().c_str());
            else if (a == "--out") opath = next();
            else if (a == "--time") repeats = std::atoi(next().c_str());
            else throw std::runtime_error("unknown argument " + a);
        }
        if (level < 1 || level > 10) throw std::runtime_error("--level must be 1..10");
        Cage cage = read_obj(cagePath);
        Evaluator ev(cage, level, legacy, edgeCorner);
        Queries q;
        if (!qpath.empty()) q = read_queries(qpath);
        else if (nrandom > 0) {
            std::mt19937_64 rng(seed);
            std::uniform_int_distribution<int> fd(0, ev.numPtex - 1);
            std::uniform_real_distribution<double> ud(0.0, 1.0);
            for (long i = 0; i < nrandom; ++i) { q.face.push_back(fd(rng)); q.u.push_back(ud(rng)); q.v.push_back(ud(rng)); }
        }
        for (size_t i = 0; i < q.face.size(); ++i)
            if (q.face[i] < 0 || q.face[i] >= ev.numPtex) throw std::runtime_error("ptex face id out of range");
        if (repeats > 0) {
            std::vector<double> buf(q.face.size() * 9);
            std::string t0s, t1s;
            for (int r = 0; r < repeats; ++r) {
                for (int o = 0; o <= 1; ++o) {
                    double t0 = now();
                    ev.eval(q, o, buf.data());
                    double dt = now() - t0;
                    std::string &s = o == 0 ? t0s : t1s;
                    char tmp[64];
                    std::snprintf(tmp, sizeof tmp, "%s%.6g", s.empty() ? "" : ", ", dt);
                    s += tmp;
                }
            }
            double tp = 0;  // one more control-point update, timed on its own
            ev.set_points(cage.xyz);
            tp = ev.t_points;
            std::printf("{\"n\": %zu, \"level\": %d, \"ptex\": %d, \"patches\": %d, \"local_points\": %d, "
                        "\"setup_topology_s\": %.6g, \"setup_points_s\": %.6g, "
                        "\"order0_s\": [%s], \"order1_s\": [%s], \"checksum\": %.17g}\n",
                        q.face.size(), level, ev.numPtex, ev.table->GetNumPatchesTotal(),
                        ev.table->GetNumLocalPoints(), ev.t_topology, tp, t0s.c_str(), t1s.c_str(),
                        buf.empty() ? 0.0 : buf[0] + buf[buf.size() - 1]);
        }
        if (!opath.empty()) {
            int nd = order == 0 ? 1 : (order == 1 ? 3 : 6);
            std::vector<double> buf(q.face.size() * 3 * nd);
            ev.eval(q, order, buf.data());
            if (ends_with(opath, ".bin")) {
                std::ofstream out(opath, std::ios::binary);
                out.write((char const *)buf.data(), buf.size() * sizeof(double));
            } else {
                FILE *f = std::fopen(opath.c_str(), "w");
                if (!f) throw std::runtime_error("cannot write " + opath);
                for (size_t i = 0; i < q.face.size(); ++i) {
                    std::fprintf(f, "%d %.17g %.17g", q.face[i], q.u[i], q.v[i]);
                    for (int d = 0; d < 3 * nd; ++d) std::fprintf(f, " %.17g", buf[i * 3 * nd + d]);
                    std::fprintf(f, "\n");
                }
                std::fclose(f);
            }
        }
        if (repeats == 0 && opath.empty())
            std::printf("{\"ptex\": %d, \"patches\": %d, \"local_points\": %d, \"setup_topology_s\": %.6g, "
                        "\"setup_points_s\": %.6g}\n", ev.numPtex, ev.table->GetNumPatchesTotal(),
                        ev.table->GetNumLocalPoints(), ev.t_topology, ev.t_points);
    } catch (std::exception const &e) {
        std::fprintf(stderr, "osd_eval: %s\n", e.what());
        return 1;
    }
    return 0;
}
