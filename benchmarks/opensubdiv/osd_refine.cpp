// osd_refine: the refinement oracle of ccjax's sharp-feature tests (issue 16), linked against
// Debian's OpenSubdiv 3.5 package (libosd-dev). Our own code; no OpenSubdiv source is copied.
//
// Reads a cage OBJ with its OpenSubdiv tag lines, refines it uniformly with
// Far::TopologyRefiner (Sdc::SCHEME_CATMARK, the shape's boundary rule and crease method)
// and Far::PrimvarRefinerReal<double>, and writes level L: its vertex positions and
// face-vertex lists.
//
// Usage: osd_refine CAGE.obj LEVEL OUT.txt
// OUT.txt: "V F" on the first line, then V lines "x y z" (%.17g), then F lines
// "n i0 i1 ... i(n-1)" (0-based). Child vertices are ordered faces first
// (orderVerticesFromFacesFirst): face points, edge points, vertex points.
//
// Tags read (t NAME nint/nfloat/nstring ints floats strings): crease (vertex pairs, one
// sharpness for all or one per pair), corner (vertex ids, sharpness likewise), hole (face
// ids), interpolateboundary (0 none, 1 edge-and-corner, 2 edge-only), creasemethod
// (normal | chaikin). Other tags stop the harness (exit 3).

#include <opensubdiv/far/topologyDescriptor.h>
#include <opensubdiv/far/topologyRefinerFactory.h>
#include <opensubdiv/far/primvarRefiner.h>

#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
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

struct Cage {
    std::vector<double> xyz;
    std::vector<int> sizes, corners;
    std::vector<int> creasePairs, cornerIds, holes;
    std::vector<float> creaseSharp, cornerSharp;
    Sdc::Options::VtxBoundaryInterpolation boundary = Sdc::Options::VTX_BOUNDARY_EDGE_ONLY;
    Sdc::Options::CreasingMethod method = Sdc::Options::CREASE_UNIFORM;
};

static void fail(std::string const &msg, int code = 2) {
    std::fprintf(stderr, "osd_refine: %s\n", msg.c_str());
    std::exit(code);
}

static void readTag(Cage &c, std::istringstream &in, std::string const &where) {
    std::string name, counts;
    in >> name >> counts;
    int ni = 0, nf = 0, ns = 0;
    if (std::sscanf(counts.c_str(), "%d/%d/%d", &ni, &nf, &ns) != 3) fail(where + ": bad counts");
    std::vector<int> ints(ni);
    std::vector<float> floats(nf);
    std::vector<std::string> strings(ns);
    for (int &i : ints) if (!(in >> i)) fail(where + ": missing integer");
    for (float &f : floats) if (!(in >> f)) fail(where + ": missing float");
    for (std::string &s : strings) if (!(in >> s)) fail(where + ": missing string");
    auto sharp = [&](int k) { return nf > 1 ? floats[k] : floats[0]; };
    if (name == "crease") {
        if (ni % 2 || nf < 1) fail(where + ": bad crease");
        for (int k = 0; k < ni / 2; ++k) {
            c.creasePairs.push_back(ints[2 * k]);
            c.creasePairs.push_back(ints[2 * k + 1]);
            c.creaseSharp.push_back(sharp(k));
        }
    } else if (name == "corner") {
        if (nf < 1) fail(where + ": bad corner");
        for (int k = 0; k < ni; ++k) {
            c.cornerIds.push_back(ints[k]);
            c.cornerSharp.push_back(sharp(k));
        }
    } else if (name == "hole") {
        c.holes.insert(c.holes.end(), ints.begin(), ints.end());
    } else if (name == "interpolateboundary") {
        if (ni != 1) fail(where + ": bad interpolateboundary");
        switch (ints[0]) {
            case 0: c.boundary = Sdc::Options::VTX_BOUNDARY_NONE; break;
            case 1: c.boundary = Sdc::Options::VTX_BOUNDARY_EDGE_AND_CORNER; break;
            case 2: c.boundary = Sdc::Options::VTX_BOUNDARY_EDGE_ONLY; break;
            default: fail(where + ": bad interpolateboundary value");
        }
    } else if (name == "creasemethod") {
        if (ns != 1) fail(where + ": bad creasemethod");
        if (strings[0] == "chaikin") c.method = Sdc::Options::CREASE_CHAIKIN;
        else if (strings[0] == "normal" || strings[0] == "uniform") c.method = Sdc::Options::CREASE_UNIFORM;
        else fail(where + ": bad creasemethod value");
    } else if (name == "facevaryinginterpolateboundary" || name == "facevaryingpropagatecorners") {
        // face-varying data is not refined here
    } else {
        fail(where + ": unsupported tag " + name, 3);
    }
}

static Cage readObj(char const *path) {
    std::ifstream file(path);
    if (!file) fail(std::string("cannot open ") + path);
    Cage c;
    std::string line;
    int lineno = 0;
    while (std::getline(file, line)) {
        ++lineno;
        std::size_t hash = line.find('#');
        if (hash != std::string::npos) line.resize(hash);
        std::istringstream in(line);
        std::string key;
        if (!(in >> key)) continue;
        std::string where = std::string(path) + ":" + std::to_string(lineno);
        if (key == "v") {
            double x, y, z;
            if (!(in >> x >> y >> z)) fail(where + ": bad vertex");
            c.xyz.push_back(x); c.xyz.push_back(y); c.xyz.push_back(z);
        } else if (key == "f") {
            std::string tok;
            int n = 0;
            while (in >> tok) {
                int i = std::atoi(tok.c_str());  // stops at the first '/'
                int nv = (int)c.xyz.size() / 3;
                c.corners.push_back(i > 0 ? i - 1 : nv + i);
                ++n;
            }
            c.sizes.push_back(n);
        } else if (key == "t") {
            readTag(c, in, where);
        }
    }
    return c;
}

int main(int argc, char **argv) {
    if (argc != 4) fail("usage: osd_refine CAGE.obj LEVEL OUT.txt");
    Cage c = readObj(argv[1]);
    int level = std::atoi(argv[2]);
    if (level < 0) fail("LEVEL must be >= 0");

    Far::TopologyDescriptor desc;
    desc.numVertices = (int)c.xyz.size() / 3;
    desc.numFaces = (int)c.sizes.size();
    desc.numVertsPerFace = c.sizes.data();
    desc.vertIndicesPerFace = c.corners.data();
    desc.numCreases = (int)c.creaseSharp.size();
    desc.creaseVertexIndexPairs = c.creasePairs.data();
    desc.creaseWeights = c.creaseSharp.data();
    desc.numCorners = (int)c.cornerSharp.size();
    desc.cornerVertexIndices = c.cornerIds.data();
    desc.cornerWeights = c.cornerSharp.data();
    desc.numHoles = (int)c.holes.size();
    desc.holeIndices = c.holes.data();

    Sdc::Options options;
    options.SetVtxBoundaryInterpolation(c.boundary);
    options.SetCreasingMethod(c.method);
    using Factory = Far::TopologyRefinerFactory<Far::TopologyDescriptor>;
    Far::TopologyRefiner *refiner =
        Factory::Create(desc, Factory::Options(Sdc::SCHEME_CATMARK, options));
    if (!refiner) fail("TopologyRefinerFactory failed");

    Far::TopologyRefiner::UniformOptions uniform(level);
    uniform.fullTopologyInLastLevel = true;
    uniform.orderVerticesFromFacesFirst = true;
    refiner->RefineUniform(uniform);

    std::vector<Vertex> src(desc.numVertices);
    for (int i = 0; i < desc.numVertices; ++i)
        for (int k = 0; k < 3; ++k) src[i].p[k] = c.xyz[3 * i + k];
    Far::PrimvarRefinerReal<double> primvar(*refiner);
    for (int l = 1; l <= level; ++l) {
        std::vector<Vertex> dst(refiner->GetLevel(l).GetNumVertices());
        Vertex *d = dst.data();
        primvar.Interpolate(l, src.data(), d);
        src.swap(dst);
    }

    Far::TopologyLevel const &last = refiner->GetLevel(level);
    FILE *out = std::fopen(argv[3], "w");
    if (!out) fail(std::string("cannot write ") + argv[3]);
    std::fprintf(out, "%d %d\n", last.GetNumVertices(), last.GetNumFaces());
    for (Vertex const &v : src) std::fprintf(out, "%.17g %.17g %.17g\n", v.p[0], v.p[1], v.p[2]);
    for (int f = 0; f < last.GetNumFaces(); ++f) {
        Far::ConstIndexArray fv = last.GetFaceVertices(f);
        std::fprintf(out, "%d", fv.size());
        for (int k = 0; k < fv.size(); ++k) std::fprintf(out, " %d", fv[k]);
        std::fprintf(out, "%s\n", last.IsFaceHole(f) ? " hole" : "");
    }
    std::fclose(out);
    delete refiner;
    return 0;
}
